"""rosbag2 (ROS 2 Jazzy) bags in MCAP, both directions, in pure Python.

No rclpy and no analysis here: the layout, and reading and writing it. The writer takes
schemas and provenance from its caller (the contract provides
:func:`synchro_msgs_py.schemas.schema_and_hash` and :mod:`synchro_msgs_py.provenance`).

=============  ================================================================
module         contents
=============  ================================================================
``format``     MCAP_MAGIC, record names, METADATA_VERSION, SCHEMA_ENCODING,
               TopicMetadata, type-name grammar, metadata value encoding
``qos``        QosProfile; dump_qos_profiles / parse_qos_profiles
``metadata``   metadata.yaml: build_bag_metadata, dump_yaml, write/load
``writer``     BagWriter, BagSummary (crash-safe, write-through)
``reader``     open_bag, Bag, Series, BagError (batched numpy access; CRC checks)
``sqlite``     SqliteStorage: rosbag2 sqlite3 bags through rosbags, for ``reader``
``cdr``        CDR encoders and batch decoders
``manifest``   decode_manifest, read_manifest, read_bag_records
``scan``       Scan: records up to the first torn one
``recover``    recover_bag, RecoveryReport
=============  ================================================================

Names are imported on first use, so ``import synchro_msgs_py.bag.qos`` does not load
numpy or the reader.
"""
from __future__ import annotations

from synchro_msgs_py.lazy import lazy_exports

_EXPORTS: dict[str, tuple[str, ...]] = {
    "format": ("MCAP_MAGIC", "METADATA_VERSION", "ROS_DISTRO", "DEFAULT_CHUNK_SIZE", "SCHEMA_ENCODING",
               "MESSAGE_ENCODING", "MANIFEST_RECORD", "STATUS_RECORD", "ROSBAG2_RECORD", "BagExistsError",
               "TopicMetadata", "split_type_name", "normalize_type", "encode_values", "decode_values"),
    "qos": ("QosProfile", "DURATION_INFINITE", "DURATION_UNSPECIFIED", "dump_qos_profiles",
            "parse_qos_profiles"),
    "metadata": ("build_bag_metadata", "dump_yaml", "write_metadata_yaml", "load_metadata_yaml"),
    "writer": ("BagWriter", "BagSummary", "SchemaSource"),
    "reader": ("Bag", "BagError", "Series", "TopicInfo", "RawMessage", "open_bag"),
    "sqlite": ("SqliteStorage",),
    "manifest": ("decode_manifest", "read_manifest", "read_bag_records"),
    "scan": ("Scan",),
    "recover": ("recover_bag", "RecoveryReport"),
}
__all__, __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
