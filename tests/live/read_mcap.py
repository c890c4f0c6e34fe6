"""Reads a live session's MCAP with the mcap and mcap-ros2-support packages (readers that are
not ours): every message, ROS 2 images decoded by their schema, grasps as JSON.

usage: read_mcap.py FILE.mcap
Prints {"profile": ..., "topics": {topic: {"schema", "count", "decoded": [...]}},
"grasps": {topic: [image ids]}}.
"""
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

topics, grasps = {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    profile = reader.get_header().profile
    for schema, channel, message in reader.iter_messages():
        t = topics.setdefault(channel.topic, {"schema": schema.name, "count": 0, "decoded": []})
        t["count"] += 1
        if channel.message_encoding == "json":
            grasps.setdefault(channel.topic, []).append(json.loads(message.data)["image"])
    images = [t for t, v in topics.items() if v["schema"].startswith("sensor_msgs/")]
    f.seek(0)
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, ros in reader.iter_decoded_messages(topics=images):
        if schema.name == "sensor_msgs/msg/Image":
            topics[channel.topic]["decoded"].append([ros.width, ros.height, ros.encoding])
        else:
            topics[channel.topic]["decoded"].append([ros.format, len(ros.data)])
print(json.dumps({"profile": profile, "topics": topics, "grasps": grasps}))
