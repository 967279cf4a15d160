"""The topic contract as the bag tools need it: which bag topic plays which role.

The roles are the rows of ``synchro_msgs_py.topics.TOPICS`` (``TopicSpec.role``,
``TopicSpec.required``). A bag is matched by the last component of each topic
name, so a node started in another namespace (``/bench/synchro/joint_states``)
is found too; the default namespace wins when several match.
"""
from __future__ import annotations

from synchro_msgs_py.bag.format import normalize_type
from synchro_msgs_py.topics import TOPICS, TopicSpec

__all__ = ["ROLE_BY_KEY", "ContractError", "resolve_roles", "role_of"]

#: Role key ("command", "state", ...) -> its row of the contract.
ROLE_BY_KEY: dict[str, TopicSpec] = {t.role: t for t in TOPICS}


class ContractError(ValueError):
    """The bag's topics do not fit the contract (missing, or of another type)."""


def _named(topic: str, spec: TopicSpec) -> bool:
    return topic == spec.name if spec.name.startswith("/") else topic.rsplit("/", 1)[-1] == spec.leaf


def role_of(topic: str, msgtype: str) -> TopicSpec | None:
    """The contract row a bag topic plays (by name, in any namespace, and type), or None."""
    for spec in TOPICS:
        if _named(topic, spec) and normalize_type(msgtype) == spec.type:
            return spec
    return None


def resolve_roles(topic_types: dict[str, str]) -> dict[str, str]:
    """Role key -> topic name in a bag with ``{topic: type}``.

    Raises
    ------
    ContractError
        A required topic is missing, or a topic with a contract name has
        another type.
    """
    out: dict[str, str] = {}
    problems = []
    for spec in TOPICS:
        cands = [t for t in topic_types if _named(t, spec)]
        default = spec.resolved()
        if not cands:
            if spec.required:
                problems.append(f"no {spec.leaf} topic ({spec.type}; expected {default})")
            continue
        good = [t for t in cands if normalize_type(topic_types[t]) == spec.type]
        if not good:
            t = cands[0]
            problems.append(f"topic {t} has type {topic_types[t] or '(none)'}, expected {spec.type}")
            continue
        out[spec.role] = default if default in good else sorted(good)[0]
    if problems:
        raise ContractError("; ".join(problems))
    return out
