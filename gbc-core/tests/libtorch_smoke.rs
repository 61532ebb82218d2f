//! libtorch links and runs from a test binary with no environment variables (rpath from build.rs).
#[test]
fn libtorch_matmul_runs() {
    let a = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).reshape([2, 2]);
    let b = a.matmul(&a);
    let v: Vec<f32> = Vec::try_from(b.flatten(0, -1)).expect("tensor to vec");
    assert_eq!(v, vec![7.0, 10.0, 15.0, 22.0]);
}
