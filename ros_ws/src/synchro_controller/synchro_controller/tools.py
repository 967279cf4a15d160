"""Small command-line tools of the package."""
from __future__ import annotations

import sys
from typing import Sequence


def recover_main(argv: Sequence[str] | None = None) -> int:
    """``synchro-bag-recover BAG_DIR... [--discard-original] [--force]``.

    Rebuilds valid bags (MCAP file and metadata.yaml) from every complete chunk of
    recordings whose recorder was killed; see :func:`synchro_msgs_py.rosbag2.recover_bag`.
    """
    from synchro_msgs_py.rosbag2 import main

    args = list(sys.argv[1:] if argv is None else argv)
    return main(["recover", *args])


if __name__ == "__main__":
    sys.exit(recover_main())
