"""The topic contract as the bag tools need it: which topic plays which role.

Names, types, joint names and the internal field order come from
``synchro_msgs_py``. A bag is matched by the last component of each topic
name, so a node started in another namespace (``/bench/synchro/joint_states``)
is found too; the default namespace wins when several match.
"""
from __future__ import annotations

from dataclasses import dataclass

from synchro_msgs_py import topics as _topics
from synchro_msgs_py.internal import INTERNAL_FIELDS
from synchro_msgs_py.joints import COORDINATE_NAMES, JOINT_NAMES
from synchro_msgs_py.phases import PHASE_CODES, PHASE_LABELS

from . import cdr

__all__ = ["ROLES", "Role", "JOINT_NAMES", "COORDINATE_NAMES", "INTERNAL_FIELDS", "PHASE_CODES",
           "PHASE_LABELS", "resolve_roles", "role_of"]


@dataclass(frozen=True)
class Role:
    """A topic of the contract: ``key`` is how the tools refer to it."""

    key: str
    name: str       # as in synchro_msgs_py.topics (relative or absolute)
    msgtype: str
    required: bool

    @property
    def default_topic(self) -> str:
        return _topics.resolve(self.name)

    @property
    def leaf(self) -> str:
        return self.name.rsplit("/", 1)[-1]


ROLES: tuple[Role, ...] = (
    Role("command", _topics.SHIFT_FORCE, _topics.topic_spec(_topics.SHIFT_FORCE).type, True),
    Role("state", _topics.JOINT_STATES, _topics.topic_spec(_topics.JOINT_STATES).type, True),
    Role("phase", _topics.PHASE, _topics.topic_spec(_topics.PHASE).type, False),
    Role("internal", _topics.INTERNAL, _topics.topic_spec(_topics.INTERNAL).type, False),
    Role("diagnostics", _topics.DIAGNOSTICS, _topics.topic_spec(_topics.DIAGNOSTICS).type, False),
    Role("clock", _topics.CLOCK, _topics.topic_spec(_topics.CLOCK).type, False),
)
ROLE_BY_KEY = {r.key: r for r in ROLES}


class ContractError(ValueError):
    """The bag's topics do not fit the contract (missing, or of another type)."""


def role_of(topic: str, msgtype: str) -> Role | None:
    """The contract role a bag topic plays (by name, in any namespace, and type), or None."""
    for role in ROLES:
        named = topic == role.name if role.name.startswith("/") else topic.rsplit("/", 1)[-1] == role.leaf
        if named and cdr.normalize_type(msgtype) == role.msgtype:
            return role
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
    for role in ROLES:
        if role.name.startswith("/"):
            cands = [t for t in topic_types if t == role.name]
        else:
            cands = [t for t in topic_types if t.rsplit("/", 1)[-1] == role.leaf]
        if not cands:
            if role.required:
                problems.append(f"no {role.leaf} topic ({role.msgtype}; expected {role.default_topic})")
            continue
        good = [t for t in cands if cdr.normalize_type(topic_types[t]) == role.msgtype]
        if not good:
            t = cands[0]
            problems.append(f"topic {t} has type {topic_types[t] or '(none)'}, expected {role.msgtype}")
            continue
        out[role.key] = role.default_topic if role.default_topic in good else sorted(good)[0]
    if problems:
        raise ContractError("; ".join(problems))
    return out
