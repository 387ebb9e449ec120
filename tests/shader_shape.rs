//! Views and data movement: contiguous copies of permuted, sliced, flipped and expanded views;
//! reshape, concat, stack, pad, index_select and index_add.

mod common;
use common::*;
use dino_sd::Tensor;

#[test]
fn views_materialise_correctly() {
    let Some(dev) = dev() else { return };
    let h = Host::new(&rand_vec(1, 2 * 3 * 5 * 7), &[2, 3, 5, 7]);
    let t = upload(dev, &h);
    let p = t.permute(&[3, 1, 0, 2]);
    assert!(!p.is_contiguous());
    assert_close(
        "permute",
        &p.to_vec().unwrap(),
        &h.permute(&[3, 1, 0, 2]).data,
        Tol::ELEMENTWISE,
    );
    let s = t.slice(3, 2, 6).slice(0, 1, 2);
    assert_close(
        "slice",
        &s.to_vec().unwrap(),
        &h.slice(3, 2, 6).slice(0, 1, 2).data,
        Tol::ELEMENTWISE,
    );
    let f = t.flip(2);
    let want = Host::from_fn(&h.shape, |c| h.get(&[c[0], c[1], 4 - c[2], c[3]]));
    assert_close("flip", &f.to_vec().unwrap(), &want.data, Tol::ELEMENTWISE);
    let e = upload(dev, &Host::new(&[1.0, 2.0], &[2, 1])).expand(&[3, 2, 4]);
    assert_eq!(
        e.to_vec().unwrap(),
        [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0].repeat(3)
    );
    let r = p.reshape(&[7, usize::MAX]);
    assert_eq!(r.shape(), [7, 30]);
    assert_close(
        "reshape of a permuted view",
        &r.to_vec().unwrap(),
        &h.permute(&[3, 1, 0, 2]).data,
        Tol::ELEMENTWISE,
    );
    assert_eq!(t.unsqueeze(1).shape(), [2, 1, 3, 5, 7]);
    assert_eq!(t.slice(0, 0, 1).squeeze(0).shape(), [3, 5, 7]);
}

#[test]
fn concat_stack_and_pad() {
    let Some(dev) = dev() else { return };
    let a = Host::new(&rand_vec(2, 2 * 3 * 4), &[2, 3, 4]);
    let b = Host::new(&rand_vec(3, 2 * 5 * 4), &[2, 5, 4]);
    let bt = upload(dev, &b.permute(&[0, 2, 1])).permute(&[0, 2, 1]);
    let got = Tensor::concat(&[upload(dev, &a), bt], 1).to_vec().unwrap();
    let want = Host::from_fn(&[2, 8, 4], |c| {
        if c[1] < 3 {
            a.get(c)
        } else {
            b.get(&[c[0], c[1] - 3, c[2]])
        }
    });
    assert_close(
        "concat (one input non-contiguous)",
        &got,
        &want.data,
        Tol::ELEMENTWISE,
    );
    let st = Tensor::stack(&[upload(dev, &a), upload(dev, &a)], 0);
    assert_eq!(st.shape(), [2, 2, 3, 4]);
    let x = Host::new(&rand_vec(4, 3 * 4), &[3, 4]);
    let got = upload(dev, &x)
        .t()
        .pad(&[1, 0], &[2, 3], -7.0)
        .to_vec()
        .unwrap();
    let xt = x.permute(&[1, 0]);
    let want = Host::from_fn(&[7, 6], |c| {
        if c[0] >= 1 && c[0] < 5 && c[1] < 3 {
            xt.get(&[c[0] - 1, c[1]])
        } else {
            -7.0
        }
    });
    assert_close(
        "pad of a transposed view",
        &got,
        &want.data,
        Tol::ELEMENTWISE,
    );
}

#[test]
fn index_select_and_its_adjoint() {
    let Some(dev) = dev() else { return };
    let x = Host::new(&rand_vec(5, 4 * 6 * 3), &[4, 6, 3]);
    let idx = [5.0, 0.0, 5.0, 2.0, 1.0];
    let it = Tensor::from_slice(dev, &idx, &[5]).unwrap();
    let got = upload(dev, &x).index_select(1, &it).to_vec().unwrap();
    let want = Host::from_fn(&[4, 5, 3], |c| x.get(&[c[0], idx[c[1]] as usize, c[2]]));
    assert_close("index_select", &got, &want.data, Tol::ELEMENTWISE);
    let g = Host::new(&rand_vec(6, 4 * 5 * 3), &[4, 5, 3]);
    let got = upload(dev, &g).index_add(1, &it, 6).to_vec().unwrap();
    let want = Host::from_fn(&[4, 6, 3], |c| {
        (0..5)
            .filter(|&t| idx[t] as usize == c[1])
            .map(|t| g.get(&[c[0], t, c[2]]))
            .sum()
    });
    assert_close("index_add", &got, &want.data, Tol::ELEMENTWISE);
}

#[test]
#[should_panic(expected = "add: shapes [2, 3] and [4] do not broadcast")]
fn broadcast_mismatch_names_op_and_shapes() {
    let Some(dev) = dev() else {
        panic!("add: shapes [2, 3] and [4] do not broadcast (no adapter)")
    };
    let _ = Tensor::zeros(dev, &[2, 3])
        .unwrap()
        .add(&Tensor::zeros(dev, &[4]).unwrap());
}
