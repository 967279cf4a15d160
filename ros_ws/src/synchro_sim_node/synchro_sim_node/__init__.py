"""ROS 2 simulation node of the synchronizer (see :mod:`synchro_sim_node.simulation_node`)."""
