use super::*;

/// A small deterministic generator (the crate has no noise dependency).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

fn net(widths: &[usize], rng: &mut Lcg) -> Mlp {
    let layers: Vec<_> = widths
        .windows(2)
        .map(|w| {
            let (i, o) = (w[0], w[1]);
            let s = 1.0 / (i as f32).sqrt();
            (
                o,
                i,
                (0..o * i).map(|_| rng.next() * s).collect(),
                (0..o).map(|_| rng.next() * 0.1).collect(),
            )
        })
        .collect();
    Mlp::from_rows(&layers)
}

/// The forward pass in f64, one sample at a time, from the row-major weights.
fn naive(net: &Mlp, x: &[f64]) -> Vec<Vec<f64>> {
    let mut h = vec![x.to_vec()];
    let last = net.layers.len() - 1;
    for (k, l) in net.layers.iter().enumerate() {
        let (o, i) = (l.w.nrows(), l.w.ncols());
        let prev = h.last().unwrap();
        let z: Vec<f64> = (0..o)
            .map(|r| (0..i).map(|c| l.w[(r, c)] as f64 * prev[c]).sum::<f64>() + l.b[r] as f64)
            .collect();
        h.push(if k < last {
            z.iter()
                .map(|&z| if z > 0.0 { z } else { z.exp_m1() })
                .collect()
        } else {
            z
        });
    }
    h
}

#[test]
fn the_forward_pass_is_the_mlp_and_does_not_depend_on_the_split() {
    let mut rng = Lcg(1);
    let net = net(&[37, 64, 32, 5], &mut rng);
    for batch in [1, 7, 300] {
        let x = Mat::from_fn(batch, 37, |_, _| rng.next() * 2.0);
        let mut tape = Tape::default();
        let y = net.forward(x.as_ref(), &mut tape).to_owned();
        for r in 0..batch {
            let row: Vec<f64> = (0..37).map(|c| x[(r, c)] as f64).collect();
            let want = naive(&net, &row).pop().unwrap();
            for (k, w) in want.iter().enumerate() {
                assert!(
                    (y[(r, k)] as f64 - w).abs() < 1e-5,
                    "row {r} output {k}: {} vs {w}",
                    y[(r, k)]
                );
            }
        }
        // One row through alone gives the same numbers as in the batch.
        let one = Mat::from_fn(1, 37, |_, c| x[(batch - 1, c)]);
        let alone = net.forward(one.as_ref(), &mut Tape::default()).to_owned();
        for k in 0..5 {
            assert!((alone[(0, k)] - y[(batch - 1, k)]).abs() < 1e-6);
        }
    }
}

#[test]
fn the_backward_pass_matches_finite_differences() {
    let mut rng = Lcg(7);
    let net = net(&[6, 16, 8, 3], &mut rng);
    let batch = 150;
    let x = Mat::from_fn(batch, 6, |_, _| rng.next() * 2.0);
    let dy = Mat::from_fn(batch, 3, |_, _| rng.next());
    // L = sum dy * y, in f64 from the naive pass.
    let loss = |n: &Mlp| -> f64 {
        (0..batch)
            .map(|r| {
                let row: Vec<f64> = (0..6).map(|c| x[(r, c)] as f64).collect();
                let y = naive(n, &row).pop().unwrap();
                (0..3).map(|k| dy[(r, k)] as f64 * y[k]).sum::<f64>()
            })
            .sum()
    };
    let mut tape = Tape::default();
    net.forward(x.as_ref(), &mut tape);
    let mut grads = Grads::zeros_like(&net);
    net.backward(x.as_ref(), &mut tape, dy.as_ref(), &mut grads);
    let eps = 1e-3f32;
    for k in 0..net.layers.len() {
        for (i, j) in [(0, 0), (1, 2), (2, 1)] {
            let mut up = net.clone();
            up.layers[k].w[(i, j)] += eps;
            let mut down = net.clone();
            down.layers[k].w[(i, j)] -= eps;
            let fd = (loss(&up) - loss(&down)) / (2.0 * eps as f64);
            let g = grads.w[k][(i, j)] as f64;
            assert!(
                (fd - g).abs() < 1e-2 * fd.abs().max(1.0),
                "layer {k} w[{i},{j}]: {g} vs {fd}"
            );
        }
        let mut up = net.clone();
        up.layers[k].b[1] += eps;
        let mut down = net.clone();
        down.layers[k].b[1] -= eps;
        let fd = (loss(&up) - loss(&down)) / (2.0 * eps as f64);
        let g = grads.b[k][1] as f64;
        assert!(
            (fd - g).abs() < 1e-2 * fd.abs().max(1.0),
            "layer {k} b[1]: {g} vs {fd}"
        );
    }
    // The norm and the scaling see every entry.
    let n2 = grads.norm2();
    grads.scale(0.5);
    assert!((grads.norm2() - n2 / 4.0).abs() < 1e-6 * n2);
}

#[test]
fn weights_round_trip_through_rows_and_the_gemm_rate_is_measured() {
    let rows = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let net = Mlp::from_rows(&[(2, 3, rows.clone(), vec![0.0, 1.0])]);
    assert_eq!(net.weight_rows(0), rows);
    assert_eq!((net.inputs(), net.outputs(), net.macs()), (3, 2, 6));
    assert!(gemm_gflops(64, 32, 16, 0.01) > 0.0);
}

#[test]
fn the_elu_exponential_is_libms_to_two_ulp() {
    let (mut worst_exp, mut worst_elu) = (0.0f32, 0.0f32);
    let mut x = -87.0f32;
    while x <= 0.0 {
        let want = x.exp();
        worst_exp = worst_exp.max(((exp_neg(x) - want) / want).abs());
        worst_elu = worst_elu.max((exp_m1_neg(x) - (want - 1.0)).abs());
        x += 1e-3;
    }
    assert!(
        worst_exp <= 2.0 * f32::EPSILON,
        "exp: worst relative error {worst_exp}"
    );
    assert!(
        worst_elu <= 2.0 * f32::EPSILON,
        "elu: worst error {worst_elu}"
    );
    assert_eq!(exp_m1_neg(-100.0), -1.0);
    assert_eq!(exp_m1_neg(0.0), 0.0);
}

#[test]
fn the_thread_count_moves_no_output_and_only_the_order_of_the_weight_sums() {
    let mut rng = Lcg(11);
    let net = net(&[40, 96, 48, 7], &mut rng);
    let x = Mat::from_fn(512, 40, |_, _| rng.next() * 2.0);
    let dy = Mat::from_fn(512, 7, |_, _| rng.next());
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut tape = Tape::default();
            let y = net.forward(x.as_ref(), &mut tape).to_owned();
            let mut grads = Grads::zeros_like(&net);
            net.backward(x.as_ref(), &mut tape, dy.as_ref(), &mut grads);
            (y, grads)
        })
    };
    let (y1, g1) = run(1);
    for threads in [2, 3] {
        let (y, g) = run(threads);
        // Rows and columns split; each output is one row's, each activation one column's.
        assert_eq!(y, y1, "{threads} threads: outputs");
        assert_eq!(
            g.b, g1.b,
            "{threads} threads: bias gradients sum one column each"
        );
        for (a, b) in g.w.iter().zip(&g1.w) {
            let scale = (0..b.ncols())
                .flat_map(|j| column(b.as_ref(), j).iter().map(|v| v.abs()))
                .fold(0.0f32, f32::max);
            for j in 0..a.ncols() {
                for (p, q) in column(a.as_ref(), j).iter().zip(column(b.as_ref(), j)) {
                    assert!(
                        (p - q).abs() <= 1e-5 * scale,
                        "{threads} threads: {p} vs {q}"
                    );
                }
            }
        }
    }
}
