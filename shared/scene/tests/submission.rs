//! Predictions and the submission zip, read back with the zip crate; coarse-input readers.

use std::io::Read;
use std::path::{Path, PathBuf};

use flowssc_scene::coarse::{LabelEncoding, default_encoding, read_prediction};
use flowssc_scene::grid::LabelGrid;
use flowssc_scene::kitti::KittiRoot;
use flowssc_scene::npy::{NpyDtype, write_grid};
use flowssc_scene::submission::*;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("flowssc-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn zip_has_directory_entries_and_original_ids() {
    let dir = temp_dir("submission");
    let root = KittiRoot::new(dir.join("pred"));
    let mut grid = LabelGrid::empty_full();
    grid.as_mut_slice()[1] = 9; // road -> 40
    let p = write_prediction(&root, "11", "000000", &grid).unwrap();
    assert_eq!(p, dir.join("pred/sequences/11/predictions/000000.label"));
    write_prediction(&root, "11", "000005", &grid).unwrap();
    write_prediction(&root, "12", "000000", &grid).unwrap();
    let zip_path = dir.join("out/submission.zip");
    let summary = pack_submission(&root, &zip_path, Some("FlowSSC on CPU")).unwrap();
    assert_eq!(summary.sequences, vec!["11", "12"]);
    assert_eq!(summary.files, 3);

    let mut archive = zip::ZipArchive::new(std::fs::File::open(&zip_path).unwrap()).unwrap();
    let names: Vec<String> = archive
        .file_names()
        .map(|n| n.unwrap().to_string())
        .collect();
    assert_eq!(
        names,
        [
            "sequences/",
            "sequences/11/",
            "sequences/11/predictions/",
            "sequences/11/predictions/000000.label",
            "sequences/11/predictions/000005.label",
            "sequences/12/",
            "sequences/12/predictions/",
            "sequences/12/predictions/000000.label",
            "description.txt",
        ]
    );
    assert!(archive.by_name("sequences/11/").unwrap().is_dir());
    let mut bytes = Vec::new();
    archive
        .by_name("sequences/11/predictions/000005.label")
        .unwrap()
        .read_to_end(&mut bytes)
        .unwrap();
    assert_eq!(bytes.len(), 4_194_304);
    assert_eq!(&bytes[..4], &[0, 0, 40, 0]);
    let mut text = String::new();
    archive
        .by_name("description.txt")
        .unwrap()
        .read_to_string(&mut text)
        .unwrap();
    assert_eq!(text, "FlowSSC on CPU");

    // Deterministic bytes.
    let again = dir.join("again.zip");
    pack_submission(&root, &again, Some("FlowSSC on CPU")).unwrap();
    assert_eq!(
        std::fs::read(&zip_path).unwrap(),
        std::fs::read(&again).unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn refuses_class_indices_and_ignore() {
    let dir = temp_dir("submission-bad");
    let root = KittiRoot::new(&dir);
    let mut grid = LabelGrid::empty_full();
    grid.as_mut_slice()[7] = 255;
    let msg = write_prediction(&root, "11", "000000", &grid)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("voxel 7") && msg.contains("255"), "{msg}");
    // A file of class indices (road = 9) is refused when packing.
    let path = root.prediction_path("11", "000000");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let mut bytes = vec![0u8; 4_194_304];
    bytes[2] = 9;
    std::fs::write(&path, &bytes).unwrap();
    let msg = pack_submission(&root, &dir.join("s.zip"), None)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("000000.label") && msg.contains("voxel 1") && msg.contains("class indices"),
        "{msg}"
    );
    std::fs::write(&path, &bytes[..100]).unwrap();
    assert!(pack_submission(&root, &dir.join("s.zip"), None).is_err());
    let empty = KittiRoot::new(dir.join("nothing"));
    std::fs::create_dir_all(empty.sequences_dir()).unwrap();
    assert!(pack_submission(&empty, &dir.join("s.zip"), None).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn coarse_predictions_in_every_form() {
    let dir = temp_dir("coarse");
    let mut grid = LabelGrid::empty_full();
    grid.as_mut_slice()[3] = 15;
    grid.as_mut_slice()[2_097_151] = 1;
    let label = dir.join("a.label");
    flowssc_scene::voxel_io::write_label(&label, &grid).unwrap();
    assert_eq!(default_encoding(&label), LabelEncoding::OriginalIds);
    assert_eq!(
        read_prediction(&label, LabelEncoding::OriginalIds).unwrap(),
        grid
    );
    // Class indices in a .label (CGFormer without --test_mapping).
    let mut raw = vec![0u8; 4_194_304];
    raw[6] = 15;
    raw[4_194_302] = 1;
    let label_idx = dir.join("b.label");
    std::fs::write(&label_idx, &raw).unwrap();
    assert_eq!(
        read_prediction(&label_idx, LabelEncoding::ClassIndices).unwrap(),
        grid
    );
    for dtype in [NpyDtype::U8, NpyDtype::U16, NpyDtype::I64, NpyDtype::F32] {
        let npy = dir.join(format!("{dtype:?}.npy"));
        write_grid(&npy, &grid, dtype, LabelEncoding::ClassIndices).unwrap();
        assert_eq!(default_encoding(&npy), LabelEncoding::ClassIndices);
        assert_eq!(
            read_prediction(&npy, LabelEncoding::ClassIndices).unwrap(),
            grid
        );
    }
    let msg = read_prediction(Path::new("x.pkl"), LabelEncoding::ClassIndices)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("x.pkl"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}
