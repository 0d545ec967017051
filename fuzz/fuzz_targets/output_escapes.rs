//! Arbitrary text as a free-text output field: the RFC 4180 CSV field and the YAML
//! double-quoted scalar must read back as exactly the text (a position label or a ROS camera
//! name can hold any character), and the YAML size check must never panic on any input.
#![no_main]
use acvision::camera_files::{check_yaml_size, yaml_quoted};
use acvision::csv_out::field;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    // CSV: one record of two fields, the first the text.
    let line = format!("{},end\n", field(text));
    let mut r = csv::ReaderBuilder::new().has_headers(false).from_reader(line.as_bytes());
    let rec = r.records().next().expect("one record").expect("a valid record");
    assert_eq!(&rec[0], text, "CSV field reads back");
    assert_eq!(&rec[1], "end");
    // YAML: a mapping with the quoted text reads back as the text. YAML cannot carry every
    // code point (it has no escape for unpaired surrogates, which UTF-8 text cannot hold, and
    // normalises nothing else), so every str must survive.
    let doc = format!("name: {}\n", yaml_quoted(text));
    let docs = yaml_rust2::YamlLoader::load_from_str(&doc).expect("quoted YAML parses");
    assert_eq!(docs[0]["name"].as_str(), Some(text), "YAML scalar reads back");
    // The bounded pre-scan of hostile YAML: never a panic, and what it accepts the loader loads
    // without exceeding the node budget.
    if check_yaml_size(text).is_ok() {
        let _ = yaml_rust2::YamlLoader::load_from_str(text);
    }
});
