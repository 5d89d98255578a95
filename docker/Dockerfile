# bioplan on the official ROS 2 Jazzy image: apt for ROS, pip (ros2_ws/pins.txt, ROS lines skipped)
# for the science stack, colcon build, an entrypoint that sources the workspace.
# Not built in bioplan's CI (no Docker engine there); kept plain so that it is easy to check by eye.
FROM ros:jazzy

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip \
        ros-jazzy-common-interfaces ros-jazzy-std-srvs ros-jazzy-rosidl-default-generators \
        ros-jazzy-rmw-fastrtps-cpp ros-jazzy-ros2bag ros-jazzy-rosbag2-storage-mcap \
        iproute2 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /bioplan
COPY ros2_ws/pins.txt ros2_ws/bootstrap.sh ros2_ws/env.sh ros2_ws/
# system mode: /opt/ros/jazzy exists, so bootstrap installs only the pip-only science packages.
RUN ros2_ws/bootstrap.sh
COPY src/ src/
COPY Makefile pytest.ini conftest.py ./
COPY tests/ tests/
RUN bash -c '. ros2_ws/env.sh && cd ros2_ws && colcon build --base-paths ../src --cmake-args -DBUILD_TESTING=OFF'

COPY docker/entrypoint.sh /entrypoint.sh
ENV BIOPLAN_ROOT=/bioplan
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "bioplan_executor", "launch_graph"]
