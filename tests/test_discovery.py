"""Discovery defaults to this host unless the user opened it up."""
from synchro_msgs_py import DISCOVERY_ENV, default_to_localhost


def test_default_is_localhost():
    env = {}
    assert default_to_localhost(env) == "LOCALHOST" and env[DISCOVERY_ENV] == "LOCALHOST"


def test_user_choice_is_kept():
    env = {DISCOVERY_ENV: "SUBNET"}
    assert default_to_localhost(env) == "SUBNET" and env[DISCOVERY_ENV] == "SUBNET"
