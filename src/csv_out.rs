//! CSV output fields per RFC 4180: a field that holds a comma, a double quote, a CR or an LF
//! is enclosed in double quotes with every quote doubled; any other field is written as it is.
//! Every CSV the commands print (`measure --csv`, `compare`, the relative and points files)
//! writes its free-text fields (position labels) through [`field`], so a label like `a,b` or one
//! with a newline stays one field of one row.

use std::borrow::Cow;

/// The field as RFC 4180 writes it (quoted only when it must be; leading or trailing spaces
/// are quoted too, since many readers trim them otherwise).
pub fn field(s: &str) -> Cow<'_, str> {
    let needs = s.contains([',', '"', '\r', '\n']) || s.starts_with(' ') || s.ends_with(' ');
    if needs {
        Cow::Owned(format!("\"{}\"", s.replace('"', "\"\"")))
    } else {
        Cow::Borrowed(s)
    }
}

#[cfg(test)]
mod tests {
    use super::field;

    #[test]
    fn quotes_only_what_rfc_4180_needs() {
        assert_eq!(field("P1"), "P1");
        assert_eq!(field(""), "");
        assert_eq!(field("a,b\nc"), "\"a,b\nc\"");
        assert_eq!(field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(field(" x"), "\" x\"");
        // What the csv crate reads back is the original.
        for s in ["a,b\nc", "q\"q", "\r\n", " lead", "plain"] {
            let line = format!("{},1\n", field(s));
            let mut r = csv::ReaderBuilder::new()
                .has_headers(false)
                .from_reader(line.as_bytes());
            let rec = r.records().next().unwrap().unwrap();
            assert_eq!(&rec[0], s);
            assert_eq!(&rec[1], "1");
        }
    }
}
