//! ROS 2 image messages without a ROS installation: `sensor_msgs/msg/Image` and
//! `CompressedImage` read from their CDR bytes as rmw_zenoh carries them ([`cdr`]), and an
//! image's pixels as the core's RGB and depth images ([`pixels`]). Pure: no I/O, so the fuzzer
//! reaches every byte of it.

pub mod cdr;
pub mod pixels;
