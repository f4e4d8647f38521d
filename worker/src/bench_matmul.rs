//! `ata-worker bench matmul`: every matrix product of one training step of
//! the small model (numerics 2's layout), each timed on flex, as the
//! trainer calls it, and in PyTorch (`bench/torch_matmul.py`) on the same
//! shapes and operand layouts: how much of PyTorch's lead in `bench train`
//! is its products (docs/policy.md, "Numerics 2").

use std::time::Instant;

use anyhow::Context;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::policy::ModelConfig;
use crate::policy::features::{ACTION_DIM, PROPRIO_DIM};
use crate::policy::model::TOKENS_PER_STEP;

#[derive(Debug, clap::Args)]
pub struct MatmulBenchArgs {
    /// Training windows per step.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Calls of each product per timing.
    #[arg(long, default_value_t = 50)]
    pub iters: u32,
    /// Python with PyTorch installed (the reference side).
    #[arg(long, default_value = "python3")]
    pub python: std::path::PathBuf,
}

/// One product of a step, `count` times in it: `batch` products of
/// `[m, k]` by `[k, n]`, an operand marked transposed being the transposed
/// view of a row-major matrix (as autodiff's backward takes its operands).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Product {
    pub name: String,
    pub count: u32,
    pub batch: usize,
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub lhs_t: bool,
    pub rhs_t: bool,
}

/// The products of one training step of `cfg` at `b` windows: each linear
/// layer's forward (`x w`), input gradient (`dy w^T`, not for the
/// embeddings, whose inputs are data) and weight gradient (`x^T dy`), and
/// each layer's attention (scores and context, and their gradients).
pub fn step_products(cfg: &ModelConfig, b: usize) -> Vec<Product> {
    let (t, d) = (cfg.window, cfg.embed);
    let (tokens, steps) = (b * t * TOKENS_PER_STEP, b * t);
    let inner = cfg.heads * cfg.head_dim;
    let modes = cfg.gmm_modes * cfg.chunk;
    let mut out = Vec::new();
    let mut linear = |name: &str, count: u32, rows: usize, i: usize, o: usize, input_grad: bool| {
        let p = |form: &str, m, k, n, lhs_t, rhs_t| Product {
            name: format!("{name} {form}"),
            count,
            batch: 1,
            m,
            k,
            n,
            lhs_t,
            rhs_t,
        };
        out.push(p("x w", rows, i, o, false, false));
        if input_grad {
            out.push(p("dy w^T", rows, o, i, false, true));
        }
        out.push(p("x^T dy", i, rows, o, true, false));
    };
    let layers = cfg.layers as u32;
    linear("instruction", 1, steps, cfg.instruction_dim, d, false);
    linear("proprio", 1, steps, PROPRIO_DIM, d, false);
    linear("objects", 1, steps, cfg.object_dim, d, false);
    // Numerics 2: q, k and v each their own product.
    linear("q, k, v", 3 * layers, tokens, d, inner, true);
    linear("attention out", layers, tokens, inner, d, true);
    linear("fc1", layers, tokens, d, cfg.mlp, true);
    linear("fc2", layers, tokens, cfg.mlp, d, true);
    linear("head trunk1", 1, steps, d, cfg.gmm_trunk, true);
    linear("head trunk2", 1, steps, cfg.gmm_trunk, cfg.gmm_trunk, true);
    let motion = modes * ACTION_DIM;
    linear("head means", 1, steps, cfg.gmm_trunk, motion, true);
    linear("head scales", 1, steps, cfg.gmm_trunk, motion, true);
    linear("head logits", 1, steps, cfg.gmm_trunk, modes, true);
    let (bh, l, hd) = (b * cfg.heads, t * TOKENS_PER_STEP, cfg.head_dim);
    let attn = |name: &str, m, k, n, lhs_t, rhs_t| Product {
        name: format!("attention {name}"),
        count: layers,
        batch: bh,
        m,
        k,
        n,
        lhs_t,
        rhs_t,
    };
    out.push(attn("q k^T", l, hd, l, false, true));
    out.push(attn("p v", l, l, hd, false, false));
    out.push(attn("ds k", l, l, hd, false, false));
    out.push(attn("q^T ds", hd, l, l, true, false));
    out.push(attn("dc v^T", l, hd, l, false, true));
    out.push(attn("p^T dc", l, l, hd, true, false));
    out
}

/// Seconds per call of `run` over `iters` calls, after three untimed.
fn seconds_per_call(iters: u32, mut run: impl FnMut()) -> f64 {
    for _ in 0..3 {
        run();
    }
    let start = Instant::now();
    for _ in 0..iters {
        run();
    }
    start.elapsed().as_secs_f64() / f64::from(iters)
}

/// Seconds per call of `p` on flex, over `iters` calls.
fn time_flex(p: &Product, iters: u32, device: &Device) -> f64 {
    let values = |rows: usize, cols: usize| -> Vec<f32> {
        (0..p.batch * rows * cols)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
            .collect()
    };
    // A transposed operand is the swapped view of a row-major [cols, rows].
    let operand = |rows: usize, cols: usize, transposed: bool| -> Tensor<3> {
        let (r, c) = if transposed {
            (cols, rows)
        } else {
            (rows, cols)
        };
        let x = Tensor::<3>::from_data(TensorData::new(values(r, c), [p.batch, r, c]), device);
        if transposed { x.swap_dims(1, 2) } else { x }
    };
    let (lhs, rhs) = (operand(p.m, p.k, p.lhs_t), operand(p.k, p.n, p.rhs_t));
    let run = || {
        if p.batch == 1 {
            // The linear layers' products are two-dimensional.
            let two = |x: Tensor<3>| x.squeeze_dim::<2>(0);
            std::hint::black_box(two(lhs.clone()).matmul(two(rhs.clone())));
        } else {
            std::hint::black_box(lhs.clone().matmul(rhs.clone()));
        }
    };
    seconds_per_call(iters, run)
}

/// Seconds per call of the linear layers' product `p` (batch 1) with
/// [`crate::policy::gemm`] on the same operand layouts.
fn time_ours(p: &Product, iters: u32) -> f64 {
    use crate::policy::gemm::{Dims, Operand, gemm};
    let values = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 7919) % 1000) as f32 / 1000.0 - 0.5)
            .collect()
    };
    let (a, b) = (values(p.m * p.k), values(p.k * p.n));
    let mut c = vec![0.0f32; p.m * p.n];
    let dims = Dims {
        m: p.m,
        k: p.k,
        n: p.n,
    };
    let operand = |values, transposed| Operand { values, transposed };
    let run = || {
        gemm(
            dims,
            operand(&a, p.lhs_t),
            operand(&b, p.rhs_t),
            None,
            &mut c,
        );
        std::hint::black_box(&c);
    };
    seconds_per_call(iters, run)
}

/// Flex, then PyTorch, then flex again (this machine's speed drifts): per
/// product microseconds per call and the ratio, and the step's total.
pub fn matmul(args: &MatmulBenchArgs) -> anyhow::Result<()> {
    let cfg = ModelConfig::small();
    let products = step_products(&cfg, args.batch_size);
    let device = Device::flex();
    let flex_pass = || -> Vec<f64> {
        products
            .iter()
            .map(|p| time_flex(p, args.iters, &device))
            .collect()
    };
    let first = flex_pass();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/torch_matmul.py");
    let out = std::process::Command::new(&args.python)
        .arg(script)
        .arg("--products")
        .arg(serde_json::to_string(&products)?)
        .args(["--iters", &args.iters.to_string()])
        .args(["--threads", &rayon::current_num_threads().to_string()])
        .env("OMP_WAIT_POLICY", "PASSIVE")
        .output()
        .with_context(|| format!("while running {} {script}", args.python.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "the PyTorch side failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let torch: Vec<f64> = serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "while reading the PyTorch side's output {:?}",
            String::from_utf8_lossy(&out.stdout)
        )
    })?;
    anyhow::ensure!(
        torch.len() == products.len(),
        "the PyTorch side timed {} products of {}",
        torch.len(),
        products.len()
    );
    let second = flex_pass();
    let ours: Vec<Option<f64>> = products
        .iter()
        .map(|p| (p.batch == 1).then(|| time_ours(p, args.iters)))
        .collect();
    println!(
        "the small model's matrix products of one training step, batch {}, {} thread(s), {} calls each",
        args.batch_size,
        rayon::current_num_threads(),
        args.iters
    );
    println!(
        "{:<26} {:>5} {:>18} {:>10} {:>10} {:>7} {:>10} {:>7}",
        "product", "count", "batch x m x k x n", "flex us", "torch us", "ratio", "ours us", "ratio"
    );
    let (mut flex_step, mut torch_step, mut passes) = (0.0, 0.0, (0.0, 0.0));
    // The linear layers' products alone: flex, PyTorch, ours.
    let mut linear = (0.0, 0.0, 0.0);
    for (i, p) in products.iter().enumerate() {
        let flex = (first[i] + second[i]) / 2.0;
        let count = f64::from(p.count);
        flex_step += flex * count;
        torch_step += torch[i] * count;
        passes.0 += first[i] * count;
        passes.1 += second[i] * count;
        let (ours_us, ours_ratio) = match ours[i] {
            Some(t) => {
                linear.0 += flex * count;
                linear.1 += torch[i] * count;
                linear.2 += t * count;
                (format!("{:.1}", t * 1e6), format!("{:.2}", t / torch[i]))
            }
            None => (String::from("-"), String::from("-")),
        };
        println!(
            "{:<26} {:>5} {:>18} {:>10.1} {:>10.1} {:>7.2} {:>10} {:>7}",
            p.name,
            p.count,
            format!("{}x{}x{}x{}", p.batch, p.m, p.k, p.n),
            flex * 1e6,
            torch[i] * 1e6,
            flex / torch[i],
            ours_us,
            ours_ratio
        );
    }
    println!(
        "step's products: flex {:.2} ms (passes {:.2} and {:.2}), PyTorch {:.2} ms: ratio flex/torch {:.2}",
        flex_step * 1e3,
        passes.0 * 1e3,
        passes.1 * 1e3,
        torch_step * 1e3,
        flex_step / torch_step
    );
    println!(
        "the linear layers' products: flex {:.2} ms, PyTorch {:.2} ms, ours (policy::gemm) {:.2} ms: ours/torch {:.2}, flex/ours {:.2}",
        linear.0 * 1e3,
        linear.1 * 1e3,
        linear.2 * 1e3,
        linear.2 / linear.1,
        linear.0 / linear.2
    );
    Ok(())
}
