"""The operator's tools: the ROS client, the command line and the web station.

=======================  ===================================================================
module                   job
=======================  ===================================================================
:mod:`.client`           :class:`OperatorClient`: the graph's services and actions (ROS)
:mod:`.cli`              ``ros2 run bioplan_executor operator ...`` (ROS)
:mod:`.station_core`     the station's configuration, token gate, history (ROS-free)
:mod:`.page`             the station's page: layout, refresh, workflow (ROS through the app)
:mod:`.app`              ``operator_gui``: the web server with a ROS node in it
=======================  ===================================================================
"""
