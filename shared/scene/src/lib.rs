//! SemanticKITTI scene data: file formats, label maps, official metrics, pictures, and a
//! synthetic driving-scene generator.
//!
//! Everything here matches the community's definitions (`semantic-kitti-api`, MonoScene) byte for
//! byte; readers reject bad input with an error naming the file, the expectation and what was
//! found.
