"""MAVLink plumbing for famdq: the project dialect, connections, signing.

    from famdq_link.mavlink import open_connection, load_signing_key, signing_stats, dialect

`dialect` is the generated module of famdq.xml (every common message plus FAMDQ_MODULE_FF and
FAMDQ_LINK_STATS); regenerate it with `python -m famdq_link.mavlink.regen` (`--check` to verify).
"""

import os

os.environ["MAVLINK20"] = "1"  # before any pymavlink import (FACTS.md)

from famdq_link.mavlink import famdq as dialect  # noqa: E402
from famdq_link.mavlink.connection import ACCEPTED_FORMS, local_port, open_connection, parse_connection  # noqa: E402
from famdq_link.mavlink.signing import (  # noqa: E402
    DEFAULT_ALLOW_UNSIGNED,
    FamdqMAVLink,
    load_signing_key,
    setup_signing,
    signing_stats,
)
from famdq_link.mavlink.transport import ByteTransport, TransportMavfile  # noqa: E402

__all__ = [
    "ACCEPTED_FORMS",
    "ByteTransport",
    "DEFAULT_ALLOW_UNSIGNED",
    "FamdqMAVLink",
    "TransportMavfile",
    "dialect",
    "load_signing_key",
    "local_port",
    "open_connection",
    "parse_connection",
    "setup_signing",
    "signing_stats",
]
