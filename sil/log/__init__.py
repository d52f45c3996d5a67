"""The session log: every MAVLink message of a session as JSON in one MCAP file.

Format (the contract every reader relies on):

* one channel per message type, topic ``mavlink/<MESSAGE_NAME>``, message
  encoding ``json``, schema encoding ``jsonschema`` (generated from the
  pymavlink message class: integers with their range, numbers, fixed-length
  arrays, strings), so the file opens in Foxglove as it is;
* each message is pymavlink's ``to_dict()`` plus ``"_link"`` (``"sil"`` or
  ``"gcs"``), ``"_sysid"``, ``"_compid"`` and ``"_seq"`` of the frame;
* ``log_time`` is the session's epoch plus simulation time in ns (the
  message's ``time_usec``, else ``time_boot_ms``, else the latest simulation
  time seen), so Foxglove shows real dates (:mod:`.clock`: a fixed epoch in
  lockstep, the wall clock in real time); ``publish_time`` is wall-clock ns
  when the logger received the datagram, or the log time in a lockstep
  session's reproducible log (``sil.logger --reproducible``);
* Foxglove's well-known channels ``foxglove/tf`` (FrameTransform),
  ``foxglove/pose`` (PoseInFrame) and ``foxglove/location`` (LocationFix),
  protobuf by the Foxglove SDK, derived from the vehicle's state
  (:mod:`.foxglove`);
* metadata records ``clock`` (the epoch, first in the file), ``session``
  (scenario, seed, parameters, versions) and ``logger`` (the logger's own
  counters); ``recovery`` in recovered files.

Numbers: ``float`` fields are written with 9 significant digits, which is
exact for a float32 (re-packing gives the original bits) and three times
faster to format than ``repr``; ``double`` fields use ``repr``. JSON has no
NaN or infinity, so a NaN scalar is left out of the record and a NaN array
element is ``null`` (both read back as NaN), and +-infinity as ``1e999``/``-1e999`` (which JSON parsers, Foxglove's included,
read as infinity); -0.0 keeps its sign.

Rooms: :mod:`.format` (topics, names, JSON schemas), :mod:`.records`
(frames to JSON records on the logger's hot path, records back to
messages), :mod:`.writer` (the MCAP chunk writer), :mod:`.reader` and
:mod:`.recover`. Writing is on the hot path of a lockstep session
(thousands of messages per second), so the record encoder formats each
message type with a cached ``%``-template straight from the payload's
``struct`` tuple, and the writer builds MCAP chunks itself, with mcap's
record classes for everything but the per-message record
(``benchmarks/bench_logger.py`` compares both with ``mcap.Writer`` and
pymavlink in one run). Small chunks (64 KiB) keep a crash's loss small;
:func:`.recover.recover` rebuilds a complete file from a cut one.
"""

from .errors import LogError
from .reader import LogReader, LogRecord
from .recover import Recovery, recover
from .writer import LogWriter

__all__ = ["LogError", "LogReader", "LogRecord", "LogWriter", "Recovery", "recover"]
