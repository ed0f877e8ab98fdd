//! Criterion benches of the kernels at model shapes.
fn main() {}
