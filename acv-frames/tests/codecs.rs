//! The PGM and PNG codecs and the file reader on hand-made bytes (the round trips of rendered
//! frames at every depth are in `acv-sim/tests/sensor_io.rs`, which needs the renderer).

use acv_frames::{Frame, FrameError, decode_frame, decode_pgm, decode_png, encode_pgm, encode_png};

#[test]
fn pgm_reader_accepts_comments_and_rejects_garbage() {
    let ok = b"P5 # a comment\n# another\n3 2\n# here too\n255\n\x00\x01\x02\x03\x04\xff";
    let f = decode_pgm(ok).unwrap();
    assert_eq!((f.width, f.height, f.bits), (3, 2, 8));
    assert_eq!(f.data, vec![0, 1, 2, 3, 4, 255]);
    let f = decode_pgm(b"P5\n2 1\n1000\n\x03\xe8\x00\x07").unwrap();
    assert_eq!((f.bits, f.data.clone()), (10, vec![1000, 7]));
    for bad in [
        &b""[..],
        b"P6\n1 1\n255\n\x00",
        b"P5\n1 1\n255\n",
        b"P5\n0 1\n255\n",
        b"P5\n1 1\n0\n\x00",
        b"P5\n1 1\n70000\n\x00\x00",
        b"P5\n2 1\n1000\n\x03\xe9\x00\x07",
        b"P5\n99999999999 1\n255\n",
        b"P5\n1 1 255\n",
    ] {
        assert!(decode_pgm(bad).is_err(), "{:?}", String::from_utf8_lossy(bad));
    }
    assert!(decode_png(b"\x89PNG\r\n\x1a\nnope").is_err());
    let bad = Frame {
        width: 2,
        height: 1,
        bits: 8,
        data: vec![1, 256],
    };
    assert!(encode_pgm(&bad).is_err());
}

#[test]
fn files_are_told_apart_by_their_bytes_and_errors_name_the_file() {
    let f = Frame {
        width: 3,
        height: 2,
        bits: 12,
        data: vec![0, 1, 2, 3, 4000, 4095],
    };
    assert_eq!(decode_frame(&encode_pgm(&f).unwrap(), "a.png").unwrap(), f);
    assert_eq!(decode_frame(&encode_png(&f).unwrap(), "a.pgm").unwrap(), f);
    let e = decode_frame(b"GIF89a", "x.gif").unwrap_err();
    assert!(matches!(e, FrameError::UnknownFormat { .. }), "{e:?}");
    assert_eq!(
        e.to_string(),
        "UnknownFormat: x.gif is not a binary PGM (P5), PNG, JPEG or TIFF"
    );
    let e = decode_frame(b"P5\n1 1\n255\n", "t.pgm").unwrap_err();
    assert_eq!(e.to_string(), "Decode: t.pgm: PGM pixel data truncated");
    let e = acv_frames::read_frame("/nonexistent/frame.pgm").unwrap_err();
    assert!(
        e.to_string().starts_with("Io: cannot read /nonexistent/frame.pgm: "),
        "{e}"
    );
    // A 12-bit frame gives a 16-bit view with 12 significant bits; an 8-bit one an 8-bit view.
    assert_eq!(f.view().unwrap().bits(), 12);
    let g = Frame {
        bits: 8,
        data: vec![0, 1, 2, 3, 4, 255],
        ..f
    };
    assert!(g.with_view(|v| v.bits() == 8, |_| false).unwrap());
}
