"""``recover``: rebuild a bag whose recorder was killed, with the recorder's own recovery.

The work is done by ``synchro_msgs_py.bag.recover.recover_bag`` (it knows the
recorder's file layout: every complete, CRC-checked chunk is kept); this
module turns its outcome and its errors into the bag tools' terms.
``synchro-bag recover`` is the one command for it.
"""
from __future__ import annotations

from pathlib import Path

from synchro_msgs_py.bag.recover import recover_bag


class RecoverError(Exception):
    """Nothing to recover, or the file cannot be recovered; ``str()`` names the bag."""


def recover(bag_dir: str | Path, *, keep_original: bool = True, force: bool = False) -> str:
    """Recover one bag directory; returns a one-paragraph account of what was kept."""
    p = Path(bag_dir)
    if p.is_file() and p.suffix == ".mcap":
        p = p.parent
    try:
        rep = recover_bag(p, keep_original=keep_original, force=force)
    except (OSError, ValueError) as exc:
        text = str(exc)
        raise RecoverError(text if str(p) in text else f"{p}: {text}") from None
    lines = [f"{rep.bag_dir}: recovered {rep.message_count} messages into {rep.mcap_path.name}"
             + (f" (original kept as {rep.original_kept_as.name})" if rep.original_kept_as else "")]
    if rep.bytes_discarded:
        lines.append(f"  {rep.bytes_discarded} bytes after byte {rep.bytes_recovered_from} were discarded"
                     + (f": {rep.problem}" if rep.problem else ""))
    for topic, n in sorted(rep.counts.items()):
        lines.append(f"  {topic}: {n}")
    return "\n".join(lines)
