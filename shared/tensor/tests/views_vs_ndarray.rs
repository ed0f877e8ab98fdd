//! Property test: our strided views address the same elements as ndarray's.

use flowssc_tensor::TensorView;
use ndarray::{ArrayD, IxDyn};
use proptest::prelude::*;

fn dims_strategy() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(0usize..5, 0..=4)
}

proptest! {
    #[test]
    fn permute_narrow_index_match_ndarray(
        dims in dims_strategy(),
        perm_seed in any::<u64>(),
        narrow_seed in any::<u64>(),
    ) {
        let len: usize = dims.iter().product();
        let data: Vec<f32> = (0..len).map(|x| x as f32).collect();
        let ours = TensorView::new(&data, &dims).unwrap();
        let theirs = ArrayD::from_shape_vec(IxDyn(&dims), data.clone()).unwrap();

        // A permutation drawn from the seed.
        let mut axes: Vec<usize> = (0..dims.len()).collect();
        let mut s = perm_seed;
        for i in (1..axes.len()).rev() {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            axes.swap(i, (s >> 33) as usize % (i + 1));
        }
        let ours = ours.permuted(&axes).unwrap();
        let theirs = theirs.view().permuted_axes(IxDyn(&axes));
        let expected: Vec<f32> = theirs.iter().copied().collect();
        prop_assert_eq!(ours.to_tensor().into_vec(), expected);

        // Narrow the first axis when there is one.
        if let Some(&extent) = ours.dims().first() {
            let start = (narrow_seed as usize) % (extent + 1);
            let n = (narrow_seed as usize >> 8) % (extent - start + 1);
            let ours_n = ours.narrow(0, start, n).unwrap();
            let theirs_n = theirs.slice_axis(ndarray::Axis(0), (start..start + n).into());
            let expected: Vec<f32> = theirs_n.iter().copied().collect();
            prop_assert_eq!(ours_n.to_tensor().into_vec(), expected);
            let back = ours_n.to_ndarray();
            prop_assert_eq!(back, theirs_n);
        }
    }
}
