//! Fused attention against softmax(q k^T / sqrt(d)) v computed in f64, at the sequence lengths of
//! ViT-S/14 inputs (197 = 14x14 + 1; 1151 ~ 6 views of coarse tokens) and the degenerate ones.

mod common;
use common::*;
use dino_sd::Tensor;

fn attention_ref(q: &Host, k: &Host, v: &Host, scale: f64) -> Vec<f64> {
    let (b, nq, d) = (q.shape[0], q.shape[1], q.shape[2]);
    let (nk, dv) = (k.shape[1], v.shape[2]);
    let mut out = vec![0.0; b * nq * dv];
    let mut s = vec![0.0; nk];
    for z in 0..b {
        for i in 0..nq {
            let qi = &q.data[(z * nq + i) * d..(z * nq + i + 1) * d];
            for j in 0..nk {
                let kj = &k.data[(z * nk + j) * d..(z * nk + j + 1) * d];
                s[j] = qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f64>() * scale;
            }
            let m = s.iter().cloned().fold(f64::MIN, f64::max);
            let zsum: f64 = s.iter().map(|x| (x - m).exp()).sum();
            for j in 0..nk {
                let p = (s[j] - m).exp() / zsum;
                for e in 0..dv {
                    out[(z * nq + i) * dv + e] += p * v.data[(z * nk + j) * dv + e];
                }
            }
        }
    }
    out
}

fn check(b: usize, nq: usize, nk: usize, d: usize, seed: u64) {
    let Some(dev) = dev() else { return };
    let q = Host::new(&rand_vec(seed, b * nq * d), &[b, nq, d]);
    let k = Host::new(&rand_vec(seed + 1, b * nk * d), &[b, nk, d]);
    let v = Host::new(&rand_vec(seed + 2, b * nk * d), &[b, nk, d]);
    // Scores of a few units, as trained ViTs have, so the softmax is not flat.
    let q = q.map(|x| x * 2.0);
    let scale = 1.0 / (d as f64).sqrt();
    let want = attention_ref(&q, &k, &v, scale);
    // Both read paths (operands through textures, the default on CPU adapters, and storage) and
    // both kernel shapes (clusters of 16 queries on CPU adapters, workgroup tiles on GPUs), one
    // check at a time so that each really runs its path.
    static PATHS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    for (textures, cpu) in [(true, true), (false, true), (true, false), (false, false)] {
        dev.set_texture_operands(textures);
        dev.set_cpu_shapes(cpu);
        let got = upload(dev, &q)
            .attention(&upload(dev, &k), &upload(dev, &v), scale as f32)
            .to_vec();
        dev.set_texture_operands(dev.caps().texture_operands);
        dev.set_cpu_shapes(dev.is_cpu());
        assert_close(
            &format!("attention b{b} nq{nq} nk{nk} d{d} (textures: {textures}, cpu shapes: {cpu})"),
            &got.unwrap(),
            &want,
            Tol::ACCUM,
        );
    }
}

#[test]
fn sequence_length_1() {
    check(3, 1, 1, 64, 1);
}

#[test]
fn sequence_length_7() {
    check(2, 7, 7, 64, 2);
}

#[test]
fn sequence_length_197() {
    check(2, 197, 197, 64, 3);
}

#[test]
fn sequence_length_1151() {
    check(2, 1151, 1151, 64, 4);
}

#[test]
fn operands_past_one_texture_layer() {
    // 18 x 1000 x 64 = 1.15 M floats per operand: two layers of the flat texture layout (2^20).
    check(18, 1000, 1000, 64, 9);
}

#[test]
fn cross_attention_and_other_head_dims() {
    // Nq != Nk (M-DPT's cross-view attention), the fused path at d = 32, and the composed path at d = 6.
    check(3, 13, 29, 64, 5);
    check(2, 17, 10, 32, 6);
    check(2, 5, 9, 6, 7);
    // Head dims past 64, odd counts; at 128 and 256 the GPUs' tiles hold 16 and 8 queries, and
    // the keys span several tiles of 64 (at 256 CPU adapters take the tiles too).
    check(2, 29, 19, 96, 8);
    check(1, 37, 150, 128, 10);
    check(1, 21, 70, 256, 11);
}

#[test]
fn multi_head_layout() {
    let Some(dev) = dev() else { return };
    // [B, H, N, d] with leading axes flattened by the op, computed on a permuted (non-contiguous) view.
    let (b, n, h, d) = (2, 11, 3, 16);
    let x = Host::new(&rand_vec(8, b * n * h * d), &[b, n, h, d]);
    let t = upload(dev, &x).permute(&[0, 2, 1, 3]);
    let got = t.attention(&t, &t, 0.25).to_vec().unwrap();
    let xp = x.permute(&[0, 2, 1, 3]);
    let flat = Host {
        shape: vec![b * h, n, d],
        data: xp.data.clone(),
    };
    assert_close(
        "multi-head self-attention",
        &got,
        &attention_ref(&flat, &flat, &flat, 0.25),
        Tol::ACCUM,
    );
    assert_eq!(Tensor::attention(&t, &t, &t, 1.0).shape(), [b, h, n, d]);
}

/// The heads of a fused qkv projection read in place ([b, n, 3, h, d] sliced and permuted, no
/// copies, output written as [b, n, h, d]) give the values and gradients of the same attention
/// on contiguous copies.
#[test]
fn fused_qkv_heads_in_place_values_and_gradients() {
    let Some(dev) = dev() else { return };
    let (b, n, h, d) = (2, 9, 3, 8);
    let host = Host::new(&rand_vec(21, b * n * 3 * h * d), &[b, n, 3, h, d]);
    let r = Host::new(&rand_vec(22, b * n * h * d), &[b, n, h * d]);
    let run = |in_place: bool| {
        let qkv = upload(dev, &host).requires_grad();
        let part = |i: usize| {
            let p = qkv
                .slice(2, i, i + 1)
                .reshape(&[b, n, h, d])
                .permute(&[0, 2, 1, 3]);
            if in_place {
                p
            } else {
                p.contiguous().reshape(&[b * h, n, d])
            }
        };
        let o = part(0).attention(&part(1), &part(2), 0.3);
        let o = o
            .reshape(&[b, h, n, d])
            .permute(&[0, 2, 1, 3])
            .reshape(&[b, n, h * d]);
        let loss = o.mul(&upload(dev, &r)).sum_all();
        loss.backward().unwrap();
        (o.to_vec().unwrap(), qkv.grad().unwrap().to_vec().unwrap())
    };
    let ((o1, g1), (o2, g2)) = (run(true), run(false));
    let as_f64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    assert_close("output, heads in place", &o1, &as_f64(&o2), Tol::ACCUM);
    assert_close(
        "qkv gradient, heads in place",
        &g1,
        &as_f64(&g2),
        Tol::ACCUM,
    );
}

/// The heads of one fused qkv buffer read through textures are copied into one texture, not one
/// per operand (on a device of its own, so that no other test's copies are counted).
#[test]
fn heads_of_one_buffer_share_one_texture_copy() {
    if dev().is_none() {
        return;
    }
    let dev = &dino_sd::Device::new().unwrap();
    dev.set_texture_operands(true);
    let (b, n, h, d) = (2, 9, 3, 8);
    let host = Host::new(&rand_vec(31, b * n * 3 * h * d), &[b, n, 3, h, d]);
    let qkv = upload(dev, &host);
    qkv.realize().unwrap();
    let part = |i: usize| {
        qkv.slice(2, i, i + 1)
            .reshape(&[b, n, h, d])
            .permute(&[0, 2, 1, 3])
    };
    let before = dev.texture_copies();
    let o = part(0).attention(&part(1), &part(2), 0.3);
    o.realize().unwrap();
    assert_eq!(
        dev.texture_copies() - before,
        1,
        "texture copies of q, k and v"
    );
    // The values are those of contiguous copies (one texture per operand).
    let c = |i: usize| part(i).contiguous().reshape(&[b * h, n, d]);
    let want = c(0).attention(&c(1), &c(2), 0.3).to_vec().unwrap();
    let got = o.contiguous().reshape(&[b * h, n, d]).to_vec().unwrap();
    let want: Vec<f64> = want.iter().map(|&x| x as f64).collect();
    assert_close("heads through one texture", &got, &want, Tol::ACCUM);
}
