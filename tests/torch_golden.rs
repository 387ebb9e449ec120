//! PyTorch-semantics ops against golden values written by tools/gen_engine_golden.py (torch 2.15.0):
//! F.interpolate in every mode and both size forms, ConvTranspose2d's weight layout, exact GELU.

mod common;
use common::*;
use dino_sd::{Interp, Resize, Tensor};
use safetensors::SafeTensors;

fn load() -> Vec<u8> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/engine_torch.safetensors"
    );
    std::fs::read(path)
        .unwrap_or_else(|e| panic!("{path}: {e}; regenerate with tools/gen_engine_golden.py"))
}

fn get(st: &SafeTensors, name: &str) -> (Vec<f32>, Vec<usize>) {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("fixture lacks {name}: {e}"));
    (bytemuck::pod_collect_to_vec(t.data()), t.shape().to_vec())
}

fn tensor(dev: &dino_sd::Device, st: &SafeTensors, name: &str) -> Tensor {
    let (v, s) = get(st, name);
    Tensor::from_slice(dev, &v, &s).unwrap()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[test]
fn interpolate_matches_torch() {
    let Some(dev) = dev() else { return };
    let bytes = load();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let x = tensor(dev, &st, "interp.x");
    let cases: [(&str, Interp, Resize); 12] = [
        ("nearest_size_13x20", Interp::Nearest, Resize::Size(13, 20)),
        (
            "nearest_scale_0.6x1.3",
            Interp::Nearest,
            Resize::Scale(0.6, 1.3),
        ),
        (
            "bilinear_ac_size_14x18",
            Interp::Bilinear {
                align_corners: true,
            },
            Resize::Size(14, 18),
        ),
        (
            "bilinear_size_14x18",
            Interp::Bilinear {
                align_corners: false,
            },
            Resize::Size(14, 18),
        ),
        (
            "bilinear_size_5x4",
            Interp::Bilinear {
                align_corners: false,
            },
            Resize::Size(5, 4),
        ),
        (
            "bilinear_scale_2x2",
            Interp::Bilinear {
                align_corners: false,
            },
            Resize::Scale(2.0, 2.0),
        ),
        (
            "bilinear_ac_scale_2x2",
            Interp::Bilinear {
                align_corners: true,
            },
            Resize::Scale(2.0, 2.0),
        ),
        (
            "bicubic_size_13x9",
            Interp::Bicubic {
                align_corners: false,
            },
            Resize::Size(13, 9),
        ),
        (
            "bicubic_ac_size_13x9",
            Interp::Bicubic {
                align_corners: true,
            },
            Resize::Size(13, 9),
        ),
        (
            "bicubic_size_4x5",
            Interp::Bicubic {
                align_corners: false,
            },
            Resize::Size(4, 5),
        ),
        (
            "bicubic_aa_size_4x5",
            Interp::BicubicAntialias,
            Resize::Size(4, 5),
        ),
        (
            "bicubic_aa_size_3x20",
            Interp::BicubicAntialias,
            Resize::Size(3, 20),
        ),
    ];
    for (name, mode, resize) in cases {
        let (want, shape) = get(&st, &format!("interp.{name}"));
        let got = x.interpolate(mode, resize).unwrap();
        assert_eq!(got.shape(), shape.as_slice(), "{name}");
        assert_close(name, &got.to_vec().unwrap(), &f64s(&want), Tol::ACCUM);
    }
    let pos = tensor(dev, &st, "pos.x");
    let bicubic = Interp::Bicubic {
        align_corners: false,
    };
    let (want, _) = get(&st, "pos.scale_21.1x38.1");
    let got = pos
        .interpolate(bicubic, Resize::Scale(21.1 / 37.0, 38.1 / 37.0))
        .unwrap()
        .to_vec()
        .unwrap();
    assert_close(
        "DINOv2 +0.1 scale_factor resize",
        &got,
        &f64s(&want),
        Tol::ACCUM,
    );
    let (want, _) = get(&st, "pos.size_21x38");
    let got = pos
        .interpolate(bicubic, Resize::Size(21, 38))
        .unwrap()
        .to_vec()
        .unwrap();
    assert_close("transformers size resize", &got, &f64s(&want), Tol::ACCUM);
}

#[test]
fn conv_transpose_and_gelu_match_torch() {
    let Some(dev) = dev() else { return };
    let bytes = load();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let x = tensor(dev, &st, "convt.x");
    for (name, s, p) in [
        ("k4s4", (4, 4), (0, 0)),
        ("k2s2", (2, 2), (0, 0)),
        ("k3s2p1", (2, 2), (1, 1)),
    ] {
        let w = tensor(dev, &st, &format!("convt.{name}.w"));
        let b = tensor(dev, &st, &format!("convt.{name}.b"));
        let (want, shape) = get(&st, &format!("convt.{name}.y"));
        let got = x.conv_transpose2d(&w, Some(&b), s, p);
        assert_eq!(got.shape(), shape.as_slice());
        assert_close(
            &format!("conv_transpose2d {name}"),
            &got.to_vec().unwrap(),
            &f64s(&want),
            Tol::ACCUM,
        );
    }
    let (want, _) = get(&st, "gelu.y");
    let got = tensor(dev, &st, "gelu.x").gelu().to_vec().unwrap();
    assert_close("gelu", &got, &f64s(&want), Tol::ELEMENTWISE);
}
