"""Reading bags with an independent MCAP reader (the ``mcap`` package and its ROS 2 decoder, not rosbags)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any


def read_mcap(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    """Topic -> [(log time ns, decoded message)], every channel of every MCAP file in the bag directory ``bag``,
    decoded from the schemas stored in the file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    for path in sorted(Path(bag).glob("*.mcap")):
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, decoded in reader.iter_decoded_messages():
                out[channel.topic].append((message.log_time, decoded))
    return out


def stamp_ns(msg: Any) -> int:
    """A decoded message's header stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
