"""synchro_sim_node's own tests, run by ``colcon test`` (the repository's tests/ hold the full suite)."""
import yaml

from synchro_sim import PARAM_SPECS
from synchro_sim_node import params_ros, simulation_node


def test_every_model_parameter_is_a_node_parameter():
    cfg = yaml.safe_load(params_ros.config_yaml())
    (node_cfg,) = cfg.values()
    declared = node_cfg["ros__parameters"]
    assert {s.name for s in PARAM_SPECS} <= set(declared)


def test_entry_point():
    assert callable(simulation_node.main)
