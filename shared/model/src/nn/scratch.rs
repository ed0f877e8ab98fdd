//! Grow-once scratch buffers: the hot path reuses them and allocates only when a frame needs
//! more room than any frame before it.

/// Returns the first `len` elements of `buf`, growing it (zero-filled) when it is shorter.
/// The contents are whatever the last user left; callers overwrite what they read.
pub fn grow(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    &mut buf[..len]
}
