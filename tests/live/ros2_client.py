"""Cameras that speak ROS 2, not ours: sensor_msgs/msg/Image and CompressedImage serialised by
rosbags' CDR serialiser, published with eclipse-zenoh on the cell's keys and on an rmw_zenoh-style
ROS 2 topic key.

usage: ros2_client.py ENDPOINT CELL MANIFEST.json

The manifest (written by tests/live.rs) lists frames: name, png, tiff, width, height, and raw
files rgb (RGB bytes) and depth (float32 little-endian metres). Cameras:
  1    rgb8 Image on our key, 32FC1 depth on our depth key, paired by name (attachment)
  ros  bgr8 Image on 0/cam/color/image_raw/..., 32FC1 depth on 0/cam/depth/image_raw/...,
       paired by header stamp (100 + frame index); colour before depth
  2    CompressedImage (png) with TIFF depth, paired by name
  3    rgb8 Image with 16UC1 (millimetre) depth, paired by stamp
  4    a depth frame with no colour frame
  5    a camera that disappears (its session closes) and comes back
  6    an Image whose data is shorter than its sizes say
then one detect query: rgb8 Image payload, 32FC1 depth as attachment, ?name=.
Prints {"<camera>": [grasps...], "detect": {...}}.
"""
import json, os, sys
import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore
from results import Grasps, connect

endpoint, cell, manifest = sys.argv[1], sys.argv[2], sys.argv[3]
frames = json.load(open(manifest))["frames"]
ts = get_typestore(Stores.ROS2_HUMBLE)
T = ts.types
IMAGE = zenoh.Encoding.APPLICATION_CDR.with_schema("sensor_msgs/msg/Image")
COMPRESSED = zenoh.Encoding.APPLICATION_CDR.with_schema("sensor_msgs/msg/CompressedImage")
HASH = "RIHS01_" + "5" * 64
ROS_COLOUR = f"0/cam/color/image_raw/sensor_msgs::msg::dds_::Image_/{HASH}"
ROS_DEPTH = f"0/cam/depth/image_raw/sensor_msgs::msg::dds_::Image_/{HASH}"


def header(sec):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=0), frame_id="camera_optical_frame")


def image_msg(f, encoding, sec=0):
    w, h = f["width"], f["height"]
    if encoding in ("rgb8", "bgr8"):
        px = np.fromfile(f["rgb"], dtype=np.uint8).reshape(h, w, 3)
        data, step = (px if encoding == "rgb8" else px[:, :, ::-1]).tobytes(), w * 3
    else:
        metres = np.fromfile(f["depth"], dtype="<f4")
        if encoding == "32FC1":
            data, step = metres.tobytes(), w * 4
        else:  # 16UC1 millimetres, 0 a hole
            mm = np.where(np.isfinite(metres) & (metres > 0), np.round(metres * 1000), 0).clip(0, 65535)
            data, step = mm.astype("<u2").tobytes(), w * 2
    msg = T["sensor_msgs/msg/Image"](header=header(sec), height=h, width=w, encoding=encoding, is_bigendian=0, step=step, data=np.frombuffer(data, dtype=np.uint8))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))


def compressed_msg(f):
    png = open(f["png"], "rb").read()
    msg = T["sensor_msgs/msg/CompressedImage"](header=header(0), format="png", data=np.frombuffer(png, dtype=np.uint8))
    return bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))


cameras = ["1", "ros", "2", "3", "4", "5", "6"]
session = connect(endpoint)
grasps = Grasps(session, cell, cameras)
got, wait_for = grasps.got, grasps.wait_for
key = lambda camera, what: f"grasp/{cell}/camera/{camera}/{what}"

for i, f in enumerate(frames):
    session.put(key("1", "depth"), image_msg(f, "32FC1"), encoding=IMAGE, attachment=f["name"])
    session.put(key("1", "image"), image_msg(f, "rgb8"), encoding=IMAGE, attachment=f["name"])
    wait_for("1", i + 1)
    # As rmw_zenoh publishes: no encoding of ours, a binary attachment (sequence number, time,
    # gid) that is not a name; colour first, its depth after.
    rmw_attachment = bytes(range(33))
    session.put(ROS_COLOUR, image_msg(f, "bgr8", sec=100 + i), attachment=rmw_attachment)
    session.put(ROS_DEPTH, image_msg(f, "32FC1", sec=100 + i), attachment=rmw_attachment)
    wait_for("ros", i + 1)
    session.put(key("2", "depth"), open(f["tiff"], "rb").read(), encoding=zenoh.Encoding("image/tiff"), attachment=f["name"])
    session.put(key("2", "image"), compressed_msg(f), encoding=COMPRESSED, attachment=f["name"])
    wait_for("2", i + 1)

f = frames[0]
session.put(key("3", "image"), image_msg(f, "rgb8", sec=7), encoding=IMAGE)
session.put(key("3", "depth"), image_msg(f, "16UC1", sec=7), encoding=IMAGE)
wait_for("3", 1)
session.put(key("4", "depth"), image_msg(f, "32FC1", sec=8), encoding=IMAGE)
wait_for("4", 1)

short = T["sensor_msgs/msg/Image"](header=header(9), height=480, width=640, encoding="rgb8", is_bigendian=0, step=1920, data=np.zeros(10, dtype=np.uint8))
session.put(key("6", "image"), bytes(ts.serialize_cdr(short, "sensor_msgs/msg/Image")), encoding=IMAGE)
wait_for("6", 1)

# Camera 5 goes away and comes back with a new session.
for i, f in enumerate(frames[:2]):
    camera = connect(endpoint)
    camera.put(key("5", "depth"), image_msg(f, "32FC1"), encoding=IMAGE, attachment=f["name"])
    camera.put(key("5", "image"), image_msg(f, "rgb8"), encoding=IMAGE, attachment=f["name"])
    wait_for("5", i + 1)
    camera.close()

f = frames[0]
replies = list(session.get(f"grasp/{cell}/detect?name={f['name']}", payload=image_msg(f, "rgb8"), encoding=IMAGE, attachment=image_msg(f, "32FC1"), timeout=60.0))
detect = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
if len(detect) != 1:
    sys.exit(f"detect: {len(detect)} replies")
print(json.dumps({**got, "detect": detect[0]}))
sys.stdout.flush()
session.close()
os._exit(0)
