//! Surface materials of the synthetic world: each voxel of the world holds a material id; the
//! material decides the voxel's SemanticKITTI class (for the labels) and its natural base colour
//! (for the camera image; not the label palette).

/// One material: the class it belongs to and its base colour.
#[derive(Clone, Copy, Debug)]
pub struct Material {
    /// SSC class index (0..20).
    pub class: u8,
    /// Base colour (linear-ish sRGB) before shading.
    pub rgb: [u8; 3],
}

const fn m(class: u8, rgb: [u8; 3]) -> Material {
    Material { class, rgb }
}

// Class indices (see `labels::CLASS_NAMES`).
const CAR: u8 = 1;
const BICYCLE: u8 = 2;
const MOTORCYCLE: u8 = 3;
const TRUCK: u8 = 4;
const OTHER_VEHICLE: u8 = 5;
const PERSON: u8 = 6;
const BICYCLIST: u8 = 7;
const MOTORCYCLIST: u8 = 8;
const ROAD: u8 = 9;
const PARKING: u8 = 10;
const SIDEWALK: u8 = 11;
const OTHER_GROUND: u8 = 12;
const BUILDING: u8 = 13;
const FENCE: u8 = 14;
const VEGETATION: u8 = 15;
const TRUNK: u8 = 16;
const TERRAIN: u8 = 17;
const POLE: u8 = 18;
const SIGN: u8 = 19;

/// Empty space.
pub const AIR: u8 = 0;
/// Road surface.
pub const ASPHALT: u8 = 1;
/// Painted lane line (class road, as SemanticKITTI's lane-marking maps to road).
pub const LANE_MARK: u8 = 2;
/// Parking strip surface.
pub const PARKING_ASPHALT: u8 = 3;
/// Painted parking bay line.
pub const PARKING_MARK: u8 = 4;
/// Kerb stones.
pub const CURB: u8 = 5;
/// Sidewalk paving.
pub const PAVING: u8 = 6;
/// Traffic islands, driveways, gravel.
pub const OTHER_GROUND_MAT: u8 = 7;
/// Grass.
pub const GRASS: u8 = 8;
/// Bare soil.
pub const DIRT: u8 = 9;
/// First of [`FACADE_COUNT`] facade colours.
pub const FACADE_0: u8 = 10;
/// Number of facade colours.
pub const FACADE_COUNT: u8 = 6;
/// Window glass.
pub const WINDOW: u8 = 16;
/// Doors.
pub const DOOR: u8 = 17;
/// Roofs.
pub const ROOF: u8 = 18;
/// Wooden fence.
pub const FENCE_WOOD: u8 = 19;
/// Metal fence or guard rail.
pub const FENCE_METAL: u8 = 20;
/// Hedge.
pub const HEDGE: u8 = 21;
/// First of two leaf tints.
pub const LEAVES_0: u8 = 22;
/// Tree bark.
pub const BARK: u8 = 24;
/// Metal pole.
pub const POLE_METAL: u8 = 25;
/// Blue sign face.
pub const SIGN_BLUE: u8 = 26;
/// Red sign face.
pub const SIGN_RED: u8 = 27;
/// Back of a sign.
pub const SIGN_BACK: u8 = 28;
/// First of [`CAR_PAINT_COUNT`] car paints.
pub const CAR_PAINT_0: u8 = 29;
/// Number of car paints.
pub const CAR_PAINT_COUNT: u8 = 8;
/// Car windows.
pub const CAR_GLASS: u8 = 37;
/// Car tyres.
pub const CAR_TIRE: u8 = 38;
/// Truck box.
pub const TRUCK_BOX: u8 = 39;
/// Truck cab.
pub const TRUCK_CAB: u8 = 40;
/// Truck tyres.
pub const TRUCK_TIRE: u8 = 41;
/// Bus / van / trailer body (other-vehicle).
pub const BUS_BODY: u8 = 42;
/// Bus windows.
pub const BUS_GLASS: u8 = 43;
/// Bus tyres.
pub const BUS_TIRE: u8 = 44;
/// Pedestrian jacket.
pub const PERSON_TOP: u8 = 45;
/// Pedestrian trousers.
pub const PERSON_LEGS: u8 = 46;
/// Pedestrian head.
pub const PERSON_SKIN: u8 = 47;
/// Cyclist jacket.
pub const CYCLIST_TOP: u8 = 48;
/// Cyclist head.
pub const CYCLIST_SKIN: u8 = 49;
/// The ridden bicycle (class bicyclist).
pub const CYCLIST_BIKE: u8 = 50;
/// A parked bicycle (class bicycle).
pub const BICYCLE_FRAME: u8 = 51;
/// A parked motorcycle (class motorcycle).
pub const MOTORCYCLE_BODY: u8 = 52;
/// A motorcyclist and his machine (class motorcyclist).
pub const MOTORCYCLIST_BODY: u8 = 53;
/// A motorcyclist's helmet.
pub const MOTORCYCLIST_HELMET: u8 = 54;
/// Number of materials.
pub const COUNT: usize = 55;

/// The material table, indexed by material id.
pub const MATERIALS: [Material; COUNT] = [
    m(0, [0, 0, 0]),
    m(ROAD, [92, 92, 96]),
    m(ROAD, [228, 228, 218]),
    m(PARKING, [74, 74, 80]),
    m(PARKING, [215, 215, 205]),
    m(SIDEWALK, [172, 168, 160]),
    m(SIDEWALK, [152, 142, 132]),
    m(OTHER_GROUND, [128, 116, 96]),
    m(TERRAIN, [104, 134, 62]),
    m(TERRAIN, [138, 116, 82]),
    m(BUILDING, [206, 190, 162]),
    m(BUILDING, [226, 223, 214]),
    m(BUILDING, [152, 78, 60]),
    m(BUILDING, [132, 132, 138]),
    m(BUILDING, [192, 162, 122]),
    m(BUILDING, [172, 122, 100]),
    m(BUILDING, [58, 72, 88]),
    m(BUILDING, [92, 62, 42]),
    m(BUILDING, [112, 72, 62]),
    m(FENCE, [142, 106, 72]),
    m(FENCE, [122, 127, 128]),
    m(VEGETATION, [46, 96, 40]),
    m(VEGETATION, [60, 112, 46]),
    m(VEGETATION, [88, 128, 52]),
    m(TRUNK, [88, 66, 46]),
    m(POLE, [118, 120, 122]),
    m(SIGN, [30, 72, 165]),
    m(SIGN, [195, 42, 42]),
    m(SIGN, [190, 190, 190]),
    m(CAR, [172, 32, 30]),
    m(CAR, [222, 222, 222]),
    m(CAR, [36, 36, 42]),
    m(CAR, [170, 172, 176]),
    m(CAR, [42, 72, 142]),
    m(CAR, [82, 84, 90]),
    m(CAR, [52, 92, 62]),
    m(CAR, [202, 172, 42]),
    m(CAR, [40, 50, 62]),
    m(CAR, [26, 26, 26]),
    m(TRUCK, [204, 204, 198]),
    m(TRUCK, [62, 92, 152]),
    m(TRUCK, [26, 26, 26]),
    m(OTHER_VEHICLE, [222, 182, 42]),
    m(OTHER_VEHICLE, [40, 50, 62]),
    m(OTHER_VEHICLE, [26, 26, 26]),
    m(PERSON, [152, 52, 52]),
    m(PERSON, [52, 56, 72]),
    m(PERSON, [212, 172, 142]),
    m(BICYCLIST, [40, 120, 170]),
    m(BICYCLIST, [212, 172, 142]),
    m(BICYCLIST, [30, 30, 30]),
    m(BICYCLE, [150, 30, 30]),
    m(MOTORCYCLE, [50, 50, 55]),
    m(MOTORCYCLIST, [40, 40, 45]),
    m(MOTORCYCLIST, [210, 210, 210]),
];

/// Class index of a material id (0 for air and unknown ids).
pub fn class_of(material: u8) -> u8 {
    MATERIALS.get(material as usize).map_or(0, |m| m.class)
}

/// Lookup table material id -> class index for all 256 byte values.
pub fn class_lut() -> [u8; 256] {
    let mut lut = [0u8; 256];
    for (n, mat) in MATERIALS.iter().enumerate() {
        lut[n] = mat.class;
    }
    lut
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_ids_belong_to_the_expected_classes() {
        assert_eq!(class_of(AIR), 0);
        assert_eq!(class_of(LANE_MARK), ROAD);
        assert_eq!(class_of(WINDOW), BUILDING);
        assert_eq!(class_of(FACADE_0 + FACADE_COUNT - 1), BUILDING);
        assert_eq!(class_of(CAR_PAINT_0 + CAR_PAINT_COUNT - 1), CAR);
        assert_eq!(class_of(CAR_GLASS), CAR);
        assert_eq!(class_of(LEAVES_0 + 1), VEGETATION);
        assert_eq!(class_of(BARK), TRUNK);
        assert_eq!(class_of(SIGN_BACK), SIGN);
        assert_eq!(class_of(CYCLIST_BIKE), BICYCLIST);
        assert_eq!(class_of(BICYCLE_FRAME), BICYCLE);
        assert_eq!(class_of(MOTORCYCLE_BODY), MOTORCYCLE);
        assert_eq!(class_of(MOTORCYCLIST_HELMET), MOTORCYCLIST);
        assert_eq!(class_of(BUS_TIRE), OTHER_VEHICLE);
        assert_eq!(class_of(TRUCK_TIRE), TRUCK);
        assert_eq!(class_of(PERSON_SKIN), PERSON);
        assert_eq!(class_of(GRASS), TERRAIN);
        assert_eq!(class_of(OTHER_GROUND_MAT), OTHER_GROUND);
        assert_eq!(class_of(PARKING_MARK), PARKING);
        assert_eq!(class_of(PAVING), SIDEWALK);
        assert_eq!(class_of(HEDGE), VEGETATION);
        assert_eq!(class_of(FENCE_METAL), FENCE);
        assert_eq!(class_of(POLE_METAL), POLE);
    }

    #[test]
    fn every_solid_material_has_a_non_empty_class() {
        assert!(MATERIALS[1..].iter().all(|m| (1..20).contains(&m.class)));
    }
}
