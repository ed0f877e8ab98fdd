//! The label maps against the yaml of semantic-kitti-api (`config/semantic-kitti.yaml`), embedded
//! here as text and parsed independently of the crate's tables.

use flowssc_scene::labels::*;

const YAML_LEARNING_MAP: &str = "
  0 : 0     # \"unlabeled\"
  1 : 0     # \"outlier\" mapped to \"unlabeled\" --------------------------mapped
  10: 1     # \"car\"
  11: 2     # \"bicycle\"
  13: 5     # \"bus\" mapped to \"other-vehicle\" --------------------------mapped
  15: 3     # \"motorcycle\"
  16: 5     # \"on-rails\" mapped to \"other-vehicle\" ---------------------mapped
  18: 4     # \"truck\"
  20: 5     # \"other-vehicle\"
  30: 6     # \"person\"
  31: 7     # \"bicyclist\"
  32: 8     # \"motorcyclist\"
  40: 9     # \"road\"
  44: 10    # \"parking\"
  48: 11    # \"sidewalk\"
  49: 12    # \"other-ground\"
  50: 13    # \"building\"
  51: 14    # \"fence\"
  52: 0     # \"other-structure\" mapped to \"unlabeled\" ------------------mapped
  60: 9     # \"lane-marking\" to \"road\" ---------------------------------mapped
  70: 15    # \"vegetation\"
  71: 16    # \"trunk\"
  72: 17    # \"terrain\"
  80: 18    # \"pole\"
  81: 19    # \"traffic-sign\"
  99: 0     # \"other-object\" to \"unlabeled\" ----------------------------mapped
  252: 1    # \"moving-car\" to \"car\" ------------------------------------mapped
  253: 7    # \"moving-bicyclist\" to \"bicyclist\" ------------------------mapped
  254: 6    # \"moving-person\" to \"person\" ------------------------------mapped
  255: 8    # \"moving-motorcyclist\" to \"motorcyclist\" ------------------mapped
  256: 5    # \"moving-on-rails\" mapped to \"other-vehicle\" --------------mapped
  257: 5    # \"moving-bus\" mapped to \"other-vehicle\" -------------------mapped
  258: 4    # \"moving-truck\" to \"truck\" --------------------------------mapped
  259: 5    # \"moving-other\"-vehicle to \"other-vehicle\" ----------------mapped
";

const YAML_COLOR_MAP_BGR: &str = "
  0 : [0, 0, 0]
  10: [245, 150, 100]
  11: [245, 230, 100]
  15: [150, 60, 30]
  18: [180, 30, 80]
  20: [255, 0, 0]
  30: [30, 30, 255]
  31: [200, 40, 255]
  32: [90, 30, 150]
  40: [255, 0, 255]
  44: [255, 150, 255]
  48: [75, 0, 75]
  49: [75, 0, 175]
  50: [0, 200, 255]
  51: [50, 120, 255]
  70: [0, 175, 0]
  71: [0, 60, 135]
  72: [80, 240, 150]
  80: [150, 240, 255]
  81: [0, 0, 255]
";

const YAML_LABELS: &str = "
  0: \"empty\"
  10: \"car\"
  11: \"bicycle\"
  15: \"motorcycle\"
  18: \"truck\"
  20: \"other-vehicle\"
  30: \"person\"
  31: \"bicyclist\"
  32: \"motorcyclist\"
  40: \"road\"
  44: \"parking\"
  48: \"sidewalk\"
  49: \"other-ground\"
  50: \"building\"
  51: \"fence\"
  70: \"vegetation\"
  71: \"trunk\"
  72: \"terrain\"
  80: \"pole\"
  81: \"traffic-sign\"
";

fn yaml_pairs(text: &str) -> Vec<(u16, String)> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let (k, v) = l.split_once(':').unwrap();
            let v = v.split('#').next().unwrap().trim().to_string();
            (k.trim().parse().unwrap(), v)
        })
        .collect()
}

fn yaml_learning_map() -> Vec<(u16, u8)> {
    yaml_pairs(YAML_LEARNING_MAP)
        .into_iter()
        .map(|(k, v)| (k, v.parse().unwrap()))
        .collect()
}

#[test]
fn learning_map_matches_yaml() {
    let yaml = yaml_learning_map();
    assert_eq!(yaml.len(), 34);
    assert_eq!(LEARNING_MAP.to_vec(), yaml);
    for &(id, class) in &yaml {
        assert_eq!(learning_map(id), Some(class), "id {id}");
    }
    for id in 0..=u16::MAX {
        let in_yaml = yaml.iter().any(|&(k, _)| k == id);
        assert_eq!(is_known_original(id), in_yaml, "id {id}");
    }
}

/// The LUT exactly as `evaluate_completion.py` builds it: zeros of size max+100, the map
/// written in, every 0 -> 255, then lut[0] = 0.
#[test]
fn ssc_lut_follows_the_official_construction() {
    let yaml = yaml_learning_map();
    let max_key = yaml.iter().map(|&(k, _)| k as usize).max().unwrap();
    let mut lut = vec![0i32; max_key + 100];
    for &(k, v) in &yaml {
        lut[k as usize] = i32::from(v);
    }
    for v in lut.iter_mut() {
        if *v == 0 {
            *v = 255;
        }
    }
    lut[0] = 0;
    assert_eq!(SSC_LUT.len(), lut.len());
    for (id, (&ours, &theirs)) in SSC_LUT.iter().zip(&lut).enumerate() {
        assert_eq!(i32::from(ours), theirs, "id {id}");
    }
    // The ignore rule by hand: only raw 0 stays empty; outlier, other-structure, other-object
    // become ignore.
    assert_eq!(original_to_class(0), Some(0));
    for id in [1, 52, 99] {
        assert_eq!(original_to_class(id), Some(IGNORE));
    }
    assert_eq!(original_to_class(60), Some(9));
    assert_eq!(original_to_class(252), Some(1));
    assert_eq!(original_to_class(2), None);
    assert_eq!(original_to_class(400), None);
}

#[test]
fn inverse_map_names_and_colours_match_yaml() {
    let labels = yaml_pairs(YAML_LABELS);
    let inv: Vec<u16> = labels.iter().map(|(k, _)| *k).collect();
    assert_eq!(LEARNING_MAP_INV.to_vec(), inv);
    for (c, (_, name)) in labels.iter().enumerate() {
        assert_eq!(CLASS_NAMES[c], name.trim_matches('"'));
        assert_eq!(class_name(c as u8), CLASS_NAMES[c]);
        // learning_map(inv(c)) == c: the inverse really inverts.
        assert_eq!(learning_map(LEARNING_MAP_INV[c]), Some(c as u8));
        assert_eq!(class_to_original(c as u8), Some(LEARNING_MAP_INV[c]));
    }
    let colours = yaml_pairs(YAML_COLOR_MAP_BGR);
    for (c, (id, bgr)) in colours.iter().enumerate() {
        assert_eq!(*id, LEARNING_MAP_INV[c]);
        let bgr: Vec<u8> = bgr
            .trim_matches(['[', ']'])
            .split(',')
            .map(|s| s.trim().parse().unwrap())
            .collect();
        assert_eq!(CLASS_COLORS_BGR[c].to_vec(), bgr);
        assert_eq!(CLASS_COLORS_RGB[c], [bgr[2], bgr[1], bgr[0]]);
        assert_eq!(class_color(c as u8), CLASS_COLORS_RGB[c]);
    }
    // Car is blue-ish in RGB (the yaml's [245, 150, 100] is BGR).
    assert_eq!(CLASS_COLORS_RGB[1], [100, 150, 245]);
    assert_eq!(class_to_original(IGNORE), Some(IGNORE_ORIGINAL_ID));
    assert_eq!(original_to_class(IGNORE_ORIGINAL_ID), Some(IGNORE));
    assert_eq!(class_to_original(20), None);
}
