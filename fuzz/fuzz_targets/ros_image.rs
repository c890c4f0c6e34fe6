//! ROS 2 image messages as a live cell receives them from any zenoh client: any bytes read or
//! error, and the pixels of one that reads need no more memory than its data holds.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(m) = grasp_ros::cdr::image(data) {
        assert!(m.data.len() <= data.len());
        if let Ok(c) = grasp_ros::pixels::colour(&m) {
            // mono8 triples its bytes, every other colour encoding has 3 or 4 per pixel.
            assert!(c.data.len() <= 3 * m.data.len());
            assert_eq!(c.data.len(), c.width * c.height * 3);
        }
        if let Ok(d) = grasp_ros::pixels::depth(&m) {
            assert!(d.data.len() * 2 <= m.data.len());
        }
    }
    if let Ok(m) = grasp_ros::cdr::compressed_image(data) {
        assert!(m.data.len() <= data.len());
    }
});
