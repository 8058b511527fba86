use super::*;

fn randn(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.normal() as f32).collect()
}

/// `L = sum(r * f(x))` in f64, for a fixed random `r`.
fn dot(r: &[f32], y: &[f32]) -> f64 {
    r.iter().zip(y).map(|(a, b)| *a as f64 * *b as f64).sum()
}

/// Central differences of `loss` at `x`, one coordinate at a time.
fn numeric_grad(x: &[f32], eps: f32, mut loss: impl FnMut(&[f32]) -> f64) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let mut p = x.to_vec();
            p[i] = x[i] + eps;
            let up = loss(&p);
            p[i] = x[i] - eps;
            let down = loss(&p);
            (up - down) / (2.0 * eps as f64)
        })
        .collect()
}

/// Relative error `|a - b| / |b|` of two gradient vectors.
fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    let diff: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - y).powi(2)).sum();
    let norm: f64 = b.iter().map(|y| y * y).sum();
    (diff / norm).sqrt()
}

#[test]
fn linear_gradients_match_finite_differences() {
    let mut rng = Rng::new(1, 0);
    let (batch, n_in, n_out) = (5, 4, 3);
    let (w, b, x, r) = (
        randn(&mut rng, n_in * n_out),
        randn(&mut rng, n_out),
        randn(&mut rng, batch * n_in),
        randn(&mut rng, batch * n_out),
    );
    let f = |w: &[f32], b: &[f32], x: &[f32]| {
        let mut y = vec![0.0; batch * n_out];
        linear_forward(w, b, x, batch, &mut y);
        dot(&r, &y)
    };
    let (mut dw, mut db, mut dx) = (vec![0.0; w.len()], vec![0.0; b.len()], vec![0.0; x.len()]);
    linear_backward(
        &w,
        &x,
        &r,
        batch,
        n_out,
        Some((&mut dw, &mut db)),
        Some(&mut dx),
    );
    assert!(rel_err(&dw, &numeric_grad(&w, 1e-2, |p| f(p, &b, &x))) < 1e-4);
    assert!(rel_err(&db, &numeric_grad(&b, 1e-2, |p| f(&w, p, &x))) < 1e-4);
    assert!(rel_err(&dx, &numeric_grad(&x, 1e-2, |p| f(&w, &b, p))) < 1e-4);
}

#[test]
fn relu_and_dropout_gradients_match_finite_differences() {
    let mut rng = Rng::new(2, 0);
    // Inputs away from the kink, so a step of 1e-2 never crosses it.
    let x: Vec<f32> = (0..40)
        .map(|i| (0.1 + rng.uniform() as f32) * if i % 3 == 0 { -1.0 } else { 1.0 })
        .collect();
    let r = randn(&mut rng, 40);
    let relu = |x: &[f32]| {
        let mut y = x.to_vec();
        relu_forward(&mut y);
        dot(&r, &y)
    };
    let mut a = x.clone();
    relu_forward(&mut a);
    let mut d = r.clone();
    relu_backward(&a, &mut d);
    assert!(rel_err(&d, &numeric_grad(&x, 1e-2, relu)) < 1e-4);

    let drop_rng = Rng::new(3, 0);
    let dropout = |x: &[f32]| {
        let (mut y, mut mask) = (x.to_vec(), vec![0.0; x.len()]);
        dropout_forward(&mut drop_rng.clone(), 0.25, &mut y, &mut mask);
        dot(&r, &y)
    };
    let (mut y, mut mask) = (x.clone(), vec![0.0; 40]);
    dropout_forward(&mut drop_rng.clone(), 0.25, &mut y, &mut mask);
    let zeros = mask.iter().filter(|&&m| m == 0.0).count();
    assert!(
        (4..=18).contains(&zeros),
        "{zeros} of 40 dropped at p = 0.25"
    );
    assert!(mask.iter().all(|&m| m == 0.0 || m == 1.0 / 0.75));
    let mut d = r.clone();
    dropout_backward(&mask, &mut d);
    assert!(rel_err(&d, &numeric_grad(&x, 1e-2, dropout)) < 1e-4);
}

#[test]
fn layer_norm_normalises_and_its_gradients_match_finite_differences() {
    let mut rng = Rng::new(4, 0);
    let (batch, n) = (3, 6);
    let (gain, bias, x, r) = (
        randn(&mut rng, n),
        randn(&mut rng, n),
        randn(&mut rng, batch * n),
        randn(&mut rng, batch * n),
    );
    let f = |g: &[f32], b: &[f32], x: &[f32]| {
        let (mut y, mut xh, mut is) = (x.to_vec(), vec![0.0; batch * n], vec![0.0; batch]);
        layer_norm_forward(g, b, &mut y, &mut xh, &mut is);
        dot(&r, &y)
    };
    let (mut y, mut xh, mut is) = (x.clone(), vec![0.0; batch * n], vec![0.0; batch]);
    layer_norm_forward(&[1.0; 6], &[0.0; 6], &mut y, &mut xh, &mut is);
    for row in y.chunks(n) {
        let mean = row.iter().sum::<f32>() / n as f32;
        let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(
            mean.abs() < 1e-6 && (var - 1.0).abs() < 1e-4,
            "mean {mean} var {var}"
        );
    }
    let mut y = x.clone();
    layer_norm_forward(&gain, &bias, &mut y, &mut xh, &mut is);
    let (mut dg, mut db, mut dx) = (vec![0.0; n], vec![0.0; n], r.clone());
    layer_norm_backward(&gain, &xh, &is, &mut dx, Some((&mut dg, &mut db)));
    assert!(rel_err(&dg, &numeric_grad(&gain, 1e-2, |p| f(p, &bias, &x))) < 1e-3);
    assert!(rel_err(&db, &numeric_grad(&bias, 1e-2, |p| f(&gain, p, &x))) < 1e-3);
    assert!(rel_err(&dx, &numeric_grad(&x, 1e-2, |p| f(&gain, &bias, p))) < 1e-3);
}

#[test]
fn mlp_gradients_match_finite_differences_in_every_variant() {
    let (batch, sizes) = (7, [5usize, 8, 6, 3]);
    for (layer_norm, dropout) in [(false, 0.0), (true, 0.0), (false, 0.2), (true, 0.1)] {
        let net = Mlp::new(&sizes, layer_norm, dropout);
        let mut rng = Rng::new(5, 0);
        let params = net.init(&mut rng);
        let x = randn(&mut rng, batch * 5);
        let r = randn(&mut rng, batch * 3);
        let drop_rng = Rng::new(6, 0);
        let loss = |p: &[f32], x: &[f32]| {
            let mut tape = Tape::default();
            dot(
                &r,
                net.forward(p, x, batch, Some(&mut drop_rng.clone()), &mut tape),
            )
        };
        let mut tape = Tape::default();
        net.forward(&params, &x, batch, Some(&mut drop_rng.clone()), &mut tape);
        let (mut grad, mut dx) = (vec![0.0; net.n_params()], vec![0.0; x.len()]);
        net.backward(&params, &mut tape, &r, Some(&mut grad), Some(&mut dx));
        // A step small enough not to cross a ReLU's kink (1e-3 crossed one at this seed), large
        // enough that f32 rounding stays under the tolerance (a wrong formula is off by tens of
        // percent).
        let eg = rel_err(&grad, &numeric_grad(&params, 2e-4, |p| loss(p, &x)));
        let ex = rel_err(&dx, &numeric_grad(&x, 2e-4, |v| loss(&params, v)));
        assert!(
            eg < 1e-2 && ex < 1e-2,
            "ln {layer_norm} dropout {dropout}: {eg} {ex}"
        );

        // Parameter gradients alone, and input gradients alone, are the same numbers.
        let mut grad_only = vec![0.0; net.n_params()];
        net.forward(&params, &x, batch, Some(&mut drop_rng.clone()), &mut tape);
        net.backward(&params, &mut tape, &r, Some(&mut grad_only), None);
        assert_eq!(grad_only, grad);
        let mut dx_only = vec![0.0; x.len()];
        net.forward(&params, &x, batch, Some(&mut drop_rng.clone()), &mut tape);
        net.backward(&params, &mut tape, &r, None, Some(&mut dx_only));
        assert_eq!(dx_only, dx);
    }
}

#[test]
fn batch_normalised_mlp_gradients_match_finite_differences_in_every_mode() {
    let (batch, sizes) = (9, [4usize, 7, 5, 2]);
    let net = Mlp::build(&sizes, false, 0.0, true);
    let mut rng = Rng::new(8, 0);
    let mut params = net.init(&mut rng);
    // Gains and biases away from 1 and 0, so that their gradients are tested as such.
    for p in params.iter_mut() {
        *p += 0.1 * rng.normal() as f32;
    }
    let x: Vec<f32> = randn(&mut rng, batch * 4)
        .iter()
        .map(|v| 2.0 * v + 1.0)
        .collect();
    let r = randn(&mut rng, batch * 2);
    // Plain batch normalisation (before the warm-up's end), renormalisation with r and d
    // clipped (far running statistics: their gradient is 0 either way, so the finite
    // differences see the same function), and evaluation.
    let fresh = net.new_stats();
    let mut far = net.new_stats();
    // r = sqrt(v + eps) / 100 clips to 1/3 and d = (mu - 1e4) / 100 to -5 for any batch
    // of these sizes.
    far.mean.iter_mut().for_each(|m| *m = 1e4);
    far.var.iter_mut().for_each(|v| *v = 1e4);
    far.passes = 10;
    let mut near = net.new_stats();
    near.mean.iter_mut().for_each(|m| *m = 0.5);
    near.var.iter_mut().for_each(|v| *v = 2.0);
    for (stats, train) in [(&fresh, true), (&far, true), (&near, false)] {
        fn mode(stats: &mut Stats, train: bool) -> Mode<'_> {
            if train {
                Mode::Train {
                    stats,
                    momentum: 0.9,
                    warmup: 5,
                }
            } else {
                Mode::Eval(stats)
            }
        }
        // A pass from a copy of the statistics; returns the statistics after it.
        let pass = |p: &[f32], x: &[f32], tape: &mut Tape| {
            let mut st = stats.clone();
            net.forward_with(p, x, batch, None, Some(mode(&mut st, train)), tape);
            st
        };
        let loss = |p: &[f32], x: &[f32]| {
            let mut tape = Tape::default();
            pass(p, x, &mut tape);
            dot(&r, &tape.out)
        };
        let mut tape = Tape::default();
        let st = pass(&params, &x, &mut tape);
        assert_eq!(st.passes, stats.passes + train as u64);
        assert_eq!(
            st != *stats,
            train,
            "the running statistics move in training alone"
        );
        let (mut grad, mut dx) = (vec![0.0; net.n_params()], vec![0.0; x.len()]);
        net.backward(&params, &mut tape, &r, Some(&mut grad), Some(&mut dx));
        let eg = rel_err(&grad, &numeric_grad(&params, 1e-3, |p| loss(p, &x)));
        let ex = rel_err(&dx, &numeric_grad(&x, 4e-3, |v| loss(&params, v)));
        assert!(
            eg < 1e-2 && ex < 1e-2,
            "train {train}, passes {}: {eg} {ex}",
            stats.passes
        );
        // The input gradient's last columns alone are those columns.
        pass(&params, &x, &mut tape);
        let mut tail = vec![0.0; batch];
        net.backward_to_inputs_from(&params, &mut tape, &r, None, 3, Some(&mut tail));
        let expect: Vec<f32> = dx.chunks(4).map(|row| row[3]).collect();
        assert_eq!(tail, expect);
    }
}

#[test]
fn layout_and_initialisation() {
    let net = Mlp::new(&[3, 4, 2], true, 0.0);
    // W1 3x4 + b1 4 + gain 4 + bias 4 + W2 4x2 + b2 2
    assert_eq!(net.n_params(), 12 + 4 + 8 + 8 + 2);
    let p = net.init(&mut Rng::new(0, 0));
    assert!(p[..16].iter().all(|x| x.abs() <= 1.0 / 3f32.sqrt()));
    assert_eq!(&p[16..20], &[1.0; 4]);
    assert_eq!(&p[20..24], &[0.0; 4]);
    assert!(p[24..].iter().all(|x| x.abs() <= 0.5) && p[24..].iter().any(|&x| x != 0.0));
    // Without a dropout generator the network is deterministic (evaluation mode).
    let net = Mlp::new(&[3, 4, 2], true, 0.5);
    let x = [0.3, -1.0, 2.0];
    let mut t = Tape::default();
    let y1 = net.forward(&p, &x, 1, None, &mut t).to_vec();
    assert_eq!(net.forward(&p, &x, 1, None, &mut t), &y1[..]);
    // Batch normalisation adds a gain and a bias per input of each linear layer, and running
    // statistics of the same size, mean 0 and variance 1 at the start.
    let net = Mlp::build(&[3, 4, 2], false, 0.0, true);
    assert_eq!(net.n_params(), (12 + 4 + 6) + (8 + 2 + 8));
    let p = net.init(&mut Rng::new(0, 0));
    assert_eq!((&p[16..19], &p[19..22]), (&[1.0; 3][..], &[0.0; 3][..]));
    let stats = net.new_stats();
    assert_eq!((stats.mean, stats.var), (vec![0.0; 7], vec![1.0; 7]));
}
