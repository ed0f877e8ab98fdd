//! SemanticKITTI classes and label maps (`config/semantic-kitti.yaml` of semantic-kitti-api).
//!
//! Original ids are the uint16 values stored in `.label` files; class indices `0..20` are what
//! networks predict; [`IGNORE`] (255) marks voxels left out of training and evaluation.

/// Number of SSC classes, `empty` included.
pub const NUM_CLASSES: usize = 20;

/// Class index of voxels that are ignored (never scored, never trained on).
pub const IGNORE: u8 = 255;

/// Class index of empty space.
pub const EMPTY: u8 = 0;

/// Class names in class-index order, as in the yaml's `labels` for `learning_map_inv`.
pub const CLASS_NAMES: [&str; NUM_CLASSES] = [
    "empty",
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

/// `learning_map` of the yaml: (original id, class index) for every id the dataset defines.
pub const LEARNING_MAP: [(u16, u8); 34] = [
    (0, 0),
    (1, 0),
    (10, 1),
    (11, 2),
    (13, 5),
    (15, 3),
    (16, 5),
    (18, 4),
    (20, 5),
    (30, 6),
    (31, 7),
    (32, 8),
    (40, 9),
    (44, 10),
    (48, 11),
    (49, 12),
    (50, 13),
    (51, 14),
    (52, 0),
    (60, 9),
    (70, 15),
    (71, 16),
    (72, 17),
    (80, 18),
    (81, 19),
    (99, 0),
    (252, 1),
    (253, 7),
    (254, 6),
    (255, 8),
    (256, 5),
    (257, 5),
    (258, 4),
    (259, 5),
];

/// `learning_map_inv` of the yaml: the original id written for each class index.
pub const LEARNING_MAP_INV: [u16; NUM_CLASSES] = [
    0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
];

/// Size of the official SSC lookup table: largest original id (259) + 100.
pub const SSC_LUT_LEN: usize = 359;

/// The official SSC lookup table (`evaluate_completion.py`): `learning_map`, then every result 0
/// except original id 0 becomes [`IGNORE`]; ids inside the table but absent from the yaml are
/// [`IGNORE`] too (the script's table starts as zeros).
pub const SSC_LUT: [u8; SSC_LUT_LEN] = build_ssc_lut();

/// Original id written for [`IGNORE`] voxels in `.label` files: 1 (`outlier`), which the SSC
/// rule maps back to [`IGNORE`].
pub const IGNORE_ORIGINAL_ID: u16 = 1;

const fn build_ssc_lut() -> [u8; SSC_LUT_LEN] {
    let mut lut = [IGNORE; SSC_LUT_LEN];
    let mut n = 0;
    while n < LEARNING_MAP.len() {
        let (id, class) = LEARNING_MAP[n];
        if class != 0 {
            lut[id as usize] = class;
        }
        n += 1;
    }
    lut[0] = EMPTY;
    lut
}

/// The raw yaml `learning_map` (without the SSC ignore rule); `None` for ids the yaml lacks.
pub fn learning_map(original: u16) -> Option<u8> {
    LEARNING_MAP
        .iter()
        .find(|&&(id, _)| id == original)
        .map(|&(_, class)| class)
}

/// Whether the yaml defines this original id.
pub fn is_known_original(original: u16) -> bool {
    learning_map(original).is_some()
}

/// Original id -> SSC class index (0..20 or [`IGNORE`]); `None` for ids the yaml does not define.
pub fn original_to_class(original: u16) -> Option<u8> {
    if is_known_original(original) {
        Some(SSC_LUT[original as usize])
    } else {
        None
    }
}

/// Class index -> original id; [`IGNORE`] gives [`IGNORE_ORIGINAL_ID`]; `None` for other values.
pub fn class_to_original(class: u8) -> Option<u16> {
    match class {
        IGNORE => Some(IGNORE_ORIGINAL_ID),
        c if (c as usize) < NUM_CLASSES => Some(LEARNING_MAP_INV[c as usize]),
        _ => None,
    }
}

/// Whether a byte is a valid class value (0..20 or [`IGNORE`]).
pub fn is_class_value(value: u8) -> bool {
    (value as usize) < NUM_CLASSES || value == IGNORE
}

/// `color_map` of the yaml for the classes' original ids, as written there (BGR).
pub const CLASS_COLORS_BGR: [[u8; 3]; NUM_CLASSES] = [
    [0, 0, 0],
    [245, 150, 100],
    [245, 230, 100],
    [150, 60, 30],
    [180, 30, 80],
    [255, 0, 0],
    [30, 30, 255],
    [200, 40, 255],
    [90, 30, 150],
    [255, 0, 255],
    [255, 150, 255],
    [75, 0, 75],
    [75, 0, 175],
    [0, 200, 255],
    [50, 120, 255],
    [0, 175, 0],
    [0, 60, 135],
    [80, 240, 150],
    [150, 240, 255],
    [0, 0, 255],
];

/// Class colours in RGB order (the yaml's BGR reversed), for pictures.
pub const CLASS_COLORS_RGB: [[u8; 3]; NUM_CLASSES] = bgr_to_rgb(CLASS_COLORS_BGR);

const fn bgr_to_rgb(bgr: [[u8; 3]; NUM_CLASSES]) -> [[u8; 3]; NUM_CLASSES] {
    let mut out = [[0; 3]; NUM_CLASSES];
    let mut c = 0;
    while c < NUM_CLASSES {
        out[c] = [bgr[c][2], bgr[c][1], bgr[c][0]];
        c += 1;
    }
    out
}

/// RGB colour of a class value; [`IGNORE`] and unknown values are mid grey.
pub fn class_color(class: u8) -> [u8; 3] {
    CLASS_COLORS_RGB
        .get(class as usize)
        .copied()
        .unwrap_or([128, 128, 128])
}

/// Name of a class value (`"ignore"` for [`IGNORE`], `"unknown"` for others out of range).
pub fn class_name(class: u8) -> &'static str {
    match class {
        IGNORE => "ignore",
        c => CLASS_NAMES.get(c as usize).copied().unwrap_or("unknown"),
    }
}
