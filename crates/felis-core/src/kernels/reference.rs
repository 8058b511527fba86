//! Naive implementations the tests compare the kernels against.

/// Forward pass of one state, straight from the definition, with the standard library's atan.
pub fn forward(params: &[f64], n_in: usize, h: usize, n_out: usize, x: &[f64]) -> Vec<f64> {
    let hidden: Vec<f64> = (0..h)
        .map(|j| {
            let mut z = params[n_in * h + j];
            for i in 0..n_in {
                z += x[i] * params[i * h + j];
            }
            z.atan()
        })
        .collect();
    let w2 = &params[(n_in + 1) * h..];
    (0..n_out)
        .map(|o| {
            let mut y = w2[o * (h + 1) + h];
            for j in 0..h {
                y += hidden[j] * w2[o * (h + 1) + j];
            }
            y
        })
        .collect()
}
