# bioplan: the two commands of the README are `make demo` (the main job) and `make test`.
# Both bootstrap and build as needed; every target works on a fresh clone.
SHELL := /bin/bash
WS := ros2_ws
ENV := . $(WS)/env.sh
PYTEST_ARGS ?=

.PHONY: bootstrap build browser test test-fast demo bench clean

bootstrap:
	@$(WS)/bootstrap.sh

build: bootstrap
	@$(ENV) && cd $(WS) && mkdir -p log && colcon --log-base log build --symlink-install --base-paths ../src \
	    --event-handlers console_direct- console_cohesion- summary+ \
	    --cmake-args -DBUILD_TESTING=OFF -Wno-dev > log/last_build.txt 2>&1 \
	  || { tail -60 log/last_build.txt; exit 1; }
	@tail -1 $(WS)/log/last_build.txt

# The operator station's browser tests drive Debian's chromium (never a downloaded browser).
browser:
	@test -x /usr/bin/chromium || { if [ "$$(id -u)" = 0 ]; then \
	    echo "installing chromium for the operator-station browser tests (apt-get)"; \
	    DEBIAN_FRONTEND=noninteractive apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium > /dev/null; \
	  else echo "make test: /usr/bin/chromium is missing: sudo apt-get install -y chromium (the operator-station browser tests need it)"; exit 1; fi; }

test: build browser
	@$(ENV) && python -m pytest $(PYTEST_ARGS)

# The ROS-free tiers only (core + loop; see conftest.py): minutes, no node started.
test-fast: build
	@$(ENV) && python -m pytest -m 'core or loop' $(PYTEST_ARGS)

demo: build
	@$(ENV) && ros2_ws/.venv/bin/python -m bioplan_executor.main_job

bench: build browser
	@$(ENV) && mkdir -p bench && ros2 run bioplan_safety force_bench --json bench/force.json \
	  && ros2 run bioplan_planner plan_bench --json bench/plan.json --planner bitstar --planner rrtconnect \
	  && ros2 run bioplan_executor robot_bench --json bench/robot.json --driver \
	  && ros2 run bioplan_safety monitor_bench --json bench/monitor.json \
	  && ros2 run bioplan_executor study_bench --json bench/study.json \
	  && ros2 run bioplan_executor gui_bench --json bench/gui.json \
	  && ros2 run bioplan_executor graph_bench --json bench/graph.json

clean:
	rm -rf $(WS)/build $(WS)/install $(WS)/log
