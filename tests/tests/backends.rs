//! Backend parity (issue #7): the same weights give the same logits on every backend this
//! crate builds ql-models with — flex, ndarray and wgpu (Mesa's lavapipe in CI; `.ci/run`
//! installs `mesa-vulkan-drivers`). No backend is skipped: a machine without a wgpu adapter
//! fails this test with a message that says what to install.

use std::panic::AssertUnwindSafe;

use ql_models::burn::module::Module;
use ql_models::burn::tensor::{Device, Int, Tensor, TensorData};
use ql_models::hourglass::HourglassConfig;
use ql_models::{AnchorModelConfig, Backend, PointEncoderConfig, to_vec};
use ql_token::Vocab;

/// Logits of a fixed input under the weights in `weights`, on `device`.
fn logits(config: &AnchorModelConfig, weights: &std::path::Path, device: &Device) -> Vec<f32> {
    let model = config.init(device).load_file(weights);
    let mut rng = ql_mesh::Rng::seed_from_u64(5);
    let points: Vec<f32> = (0..6 * 32).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect();
    let tokens: Vec<i64> = (0..12).map(|_| rng.below(3076) as i64).collect();
    let points = Tensor::<3>::from_data(TensorData::new(points, [1, 32, 6]), device);
    let tokens = Tensor::<2, Int>::from_data(TensorData::new(tokens, [1, 12]), device);
    to_vec(model.forward(points, None, tokens))
}

/// What a machine without a wgpu adapter lacks.
const INSTALL: &str = "For wgpu on a machine without a GPU, install Mesa's lavapipe (`apt-get install mesa-vulkan-drivers`), as `.ci/run` does.";

/// The backend's device; on Linux, wgpu's on the Vulkan API only, or a panic that says what to
/// install.
///
/// `Backend::Wgpu`'s default device lets wgpu fall back to OpenGL when Vulkan has no adapter;
/// on a machine with Mesa's OpenGL but no Vulkan driver this test then hung (at 0% CPU for 15
/// minutes, 2026-12-20) instead of failing.
fn device(backend: Backend) -> Device {
    if backend == Backend::Wgpu && cfg!(target_os = "linux") {
        let vulkan = Device::wgpu_options().graphics_api(ql_models::burn::tensor::wgpu::WgpuBackend::Vulkan).init();
        return vulkan.unwrap_or_else(|e| panic!("wgpu: no Vulkan adapter ({e}). {INSTALL}"));
    }
    backend.device().expect("enabled")
}

#[test]
fn every_backend_gives_the_same_logits_for_the_same_weights() {
    assert_eq!(Backend::enabled(), Backend::ALL.to_vec(), "this test crate builds ql-models with every backend");
    let vocab = Vocab::default();
    // Tiny fixed shapes: wgpu compiles a kernel per new shape.
    let config = AnchorModelConfig::new(
        PointEncoderConfig::new(32, 8, 2, 64, 1, 32),
        HourglassConfig::new(vocab.size() as usize, 32, 2, 64, [1, 1, 1], 32, 24),
    );
    let dir = tempfile::tempdir().expect("temp dir");
    let weights = dir.path().join("model.bpk");
    let flex = Backend::Flex.device().expect("flex");
    ql_models::init_seeded(&flex, 21, || config.init(&flex)).save_file(&weights).expect("save");
    let reference = logits(&config, &weights, &flex);
    for backend in [Backend::NdArray, Backend::Wgpu] {
        let device = device(backend);
        let out = std::panic::catch_unwind(AssertUnwindSafe(|| logits(&config, &weights, &device))).unwrap_or_else(|e| {
            let why = e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
            panic!("{backend}: the backend failed ({why}). {INSTALL}")
        });
        let diff = reference.iter().zip(&out).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        eprintln!("{backend}: max |logit − flex| = {diff:e}");
        assert!(diff <= 1e-3, "{backend}: logits differ from flex by {diff}");
    }
}
