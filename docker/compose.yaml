# Two containers on one network and one ROS_DOMAIN_ID: the robot-side node graph and an operator.
# `docker compose -f docker/compose.yaml up robot`, then
# `docker compose -f docker/compose.yaml run --rm operator ros2 run bioplan_executor operator plan`.
x-ros-env: &ros-env
  ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
  RMW_IMPLEMENTATION: rmw_fastrtps_cpp
  ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET

services:
  robot:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: bioplan:jazzy
    environment: *ros-env
    command: ["ros2", "run", "bioplan_executor", "launch_graph"]
    volumes:
      - ../bags:/bioplan/bags
    networks: [ros]
    stop_signal: SIGINT
    stop_grace_period: 20s

  operator:
    image: bioplan:jazzy
    depends_on: [robot]
    environment: *ros-env
    command: ["ros2", "run", "bioplan_executor", "operator", "status"]
    networks: [ros]

networks:
  ros:
    driver: bridge
