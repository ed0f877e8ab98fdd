//! Synthetic KITTI-layout driving scenes (placeholder; owned by the synth/render helper).
