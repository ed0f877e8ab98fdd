//! `calib.txt` parsing and writing.

use std::path::Path;

use flowssc_scene::Calib;
use proptest::prelude::*;

const SEQ08: &str = "P0: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 0.000000000000e+00 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 -3.798145000000e+02 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 4.688783000000e+01 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 1.178601000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 6.203223000000e-03
P3: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 -3.334597000000e+02 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 1.930130000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.318498000000e-03
Tr: -1.857739385241e-03 -9.999659513510e-01 -8.039975204516e-03 -4.784029760483e-03 -6.481465826011e-03 8.051860151134e-03 -9.999466081774e-01 -7.337429464231e-02 9.999773098287e-01 -1.805528627661e-03 -6.496203536139e-03 -3.339968064433e-01
";

#[test]
fn parses_sequence_08() {
    let c = Calib::parse(SEQ08, Path::new("calib.txt")).unwrap();
    assert_eq!(c.p2[0], [707.0912, 0.0, 601.8873, 46.88783]);
    assert_eq!(c.p2[1], [0.0, 707.0912, 183.1104, 0.1178601]);
    assert_eq!(c.p2[2], [0.0, 0.0, 1.0, 0.006203223]);
    assert_eq!(c.tr[2][3], -0.3339968064433);
    assert_eq!(c.intrinsics()[0][2], 601.8873);
    let again = Calib::parse(&c.to_text(), Path::new("t")).unwrap();
    assert_eq!(again, c);
}

#[test]
fn errors_name_line_and_field() {
    let bad = SEQ08.replace("4.688783000000e+01", "4.68x");
    let msg = Calib::parse(&bad, Path::new("seq/calib.txt"))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("seq/calib.txt") && msg.contains("line 3 (P2) value 4"),
        "{msg}"
    );
    let short = "P2: 1 2 3\nTr: 1 2 3 4 5 6 7 8 9 10 11 12\n";
    let msg = Calib::parse(short, Path::new("c")).unwrap_err().to_string();
    assert!(
        msg.contains("line 1 (P2)") && msg.contains("12 numbers") && msg.contains("3 numbers"),
        "{msg}"
    );
    let no_tr = "P2: 1 2 3 4 5 6 7 8 9 10 11 12\n";
    let msg = Calib::parse(no_tr, Path::new("c")).unwrap_err().to_string();
    assert!(msg.contains("Tr"), "{msg}");
    let msg = Calib::parse("garbage\n", Path::new("c"))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("line 1"), "{msg}");
    let nan = "P2: 1 2 3 4 5 6 7 8 9 10 11 NaN\nTr: 1 2 3 4 5 6 7 8 9 10 11 12\n";
    assert!(Calib::parse(nan, Path::new("c")).is_err());
}

#[test]
fn read_refuses_geometry_that_cannot_be_used() {
    let dir = std::env::temp_dir().join(format!("flowssc-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("calib.txt");
    let seq08 = Calib::parse(SEQ08, Path::new("c")).unwrap();
    seq08.write(&path).unwrap();
    assert_eq!(Calib::read(&path).unwrap(), seq08);
    type Spoil = fn(&mut Calib);
    let cases: [(Spoil, &str); 3] = [
        (
            |c| c.p2[0][0] = 0.0,
            "P2 value 1 (fx): expected a positive focal length, found 0",
        ),
        (|c| c.p2[1][1] = -5.0, "P2 value 6 (fy)"),
        (|c| c.tr[2] = [0.0; 4], "Tr rotation"),
    ];
    for (spoil, expected) in cases {
        let mut c = seq08;
        spoil(&mut c);
        c.write(&path).unwrap();
        let msg = Calib::read(&path).unwrap_err().to_string();
        assert!(msg.contains("calib.txt") && msg.contains(expected), "{msg}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

proptest! {
    #[test]
    fn never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let _ = Calib::parse_bytes(&bytes, Path::new("fuzz"));
    }

    #[test]
    fn never_panics_on_near_valid_text(s in "(P2|Tr|P0)?:? ?([-0-9.e+ ]{0,40}\n){0,4}") {
        let _ = Calib::parse(&s, Path::new("fuzz"));
    }

    #[test]
    fn round_trips(v in proptest::array::uniform24(-1e6f64..1e6)) {
        let mut c = Calib { p2: [[0.0; 4]; 3], tr: [[0.0; 4]; 3] };
        for n in 0..12 {
            c.p2[n / 4][n % 4] = v[n];
            c.tr[n / 4][n % 4] = v[n + 12];
        }
        prop_assert_eq!(Calib::parse(&c.to_text(), Path::new("t")).unwrap(), c);
    }
}
