//! Arbitrary bytes as an OpenCV or ROS camera YAML file: parsing must never panic; a camera
//! that is accepted must be usable and survive export and re-import in its format bit for bit.
#![no_main]
use acvision::camera_files::{CameraFormat, detect_format, parse_camera, write_camera};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    for format in [None, Some(CameraFormat::Opencv), Some(CameraFormat::Ros)] {
        let Ok(cam) = parse_camera(text, format) else { continue };
        assert!(cam.intrinsics.validate().is_ok(), "an accepted camera is usable");
        assert!(cam.width > 0 && cam.height > 0);
        let f = match format {
            Some(f) => f,
            None => detect_format(text).expect("a parsed file has a format"),
        };
        let back = parse_camera(&write_camera(&cam, f, "fuzz"), Some(f)).expect("an exported camera parses");
        assert_eq!(back, cam, "export and re-import give the same camera");
    }
});
