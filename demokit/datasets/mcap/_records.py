"""The MCAP records both the episode writer and the scanner lay out: markers, topics, opcodes."""

from __future__ import annotations

import struct
import threading

from mcap.opcode import Opcode

from demokit._version import __version__

START_MARKER = "demokit.episode_start"
END_MARKER = "demokit.episode_end"
STEP_TOPIC = "/step"
OBS_TOPIC = "/observation"
#: The rendered frames' topic (``foxglove.CompressedImage``), on its own channel and schema id.
RENDER_TOPIC = "/render"
_RENDER_CHANNEL = 3
_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER = int(Opcode.HEADER), int(Opcode.FOOTER)
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX = (
    int(Opcode.CHUNK), int(Opcode.MESSAGE_INDEX), int(Opcode.CHUNK_INDEX)
)  # fmt: skip
_OP_STATISTICS, _OP_METADATA = int(Opcode.STATISTICS), int(Opcode.METADATA)
_OP_METADATA_INDEX, _OP_SUMMARY_OFFSET = int(Opcode.METADATA_INDEX), int(Opcode.SUMMARY_OFFSET)
_OP_DATA_END = int(Opcode.DATA_END)
#: The only chunk compression written and read: zstd frames with their content checksum.
COMPRESSION = "zstd"


def _library() -> str:
    return f"demokit {__version__}"


_U8 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_COMP = struct.pack("<I", len(COMPRESSION)) + COMPRESSION.encode()  # the chunks' field
#: zstd level of episode chunks: level 1 compresses Pinball frames about as well as
#: level 3 (0.63 against 0.61 kB a frame) in well under half the time.
ZSTD_LEVEL = 1


_MSG = struct.Struct("<BQHIQQ")  # message record header: op, length, channel, sequence, times
_MSG_HEAD = _MSG.size
#: The fields of a message record's header, as numpy lays them out ("." keeps them
#: apart from the protobuf field names, which have none).
_MSG_FIELDS: tuple[tuple[str, str, int], ...] = (
    ("mcap.op", "u1", 0), ("mcap.length", "<u8", 1), ("mcap.channel", "<u2", 9),
    ("mcap.sequence", "<u4", 11), ("mcap.log_time", "<u8", 15), ("mcap.publish_time", "<u8", 23),
)  # fmt: skip


#: Each thread's zstd compressors and decompressor, kept: a new one costs time to warm.
_compressors = threading.local()
