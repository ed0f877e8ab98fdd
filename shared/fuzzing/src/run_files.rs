//! The files a run writes and reads back: the output manifest and the quarantine list.

use flowssc_decode::manifest::parse_manifest;
use flowssc_stage::parse_poison;

/// `frames.csv` (as tools read it back) and the supervisor's `poison` list: the first byte
/// picks which, the rest is the file.
pub fn run_files(data: &[u8]) -> bool {
    let Some((&pick, bytes)) = data.split_first() else {
        return false;
    };
    if pick & 1 == 0 {
        let Ok(text) = std::str::from_utf8(bytes) else {
            return false;
        };
        let Ok(rows) = parse_manifest(text, "fuzz/frames.csv".as_ref()) else {
            return false;
        };
        assert!(
            rows.len() <= text.lines().count(),
            "a manifest row per line"
        );
        true
    } else {
        // As `read_poison` reads it: text (not UTF-8: no list), a bad line only skipped.
        let listed = std::str::from_utf8(bytes)
            .map(parse_poison)
            .unwrap_or_default();
        assert!(
            listed.len() <= bytes.len(),
            "a poison entry per line at most"
        );
        !listed.is_empty()
    }
}
