//! TD-MPC2's MLP block (Hansen et al. 2024; nicklashansen/tdmpc2
//! `tdmpc2/common/layers.py`, `mlp` and `NormedLinear`): every hidden layer
//! is `Mish(LayerNorm(dropout(x W + b)))` (dropout on the first layer only),
//! and the last layer is either plain linear (reward, value and policy
//! heads) or `SimNorm(LayerNorm(x W + b))` (the encoder and the latent
//! dynamics); plus an [`Ensemble`] of such MLPs over one parameter vector
//! (the reference's vectorised ensemble of Q-functions).
//!
//! Forward passes keep a tape; backward passes add parameter gradients and
//! write the input gradient, checked against finite differences in the
//! tests. Dropout masks come from the caller's generator, so runs are
//! reproducible from a seed; a pass without a generator applies none
//! (evaluation, the target networks).

use rand::{Rng, RngExt as _};

use super::mlp::{LinearSlots, NormSlots, norm_backward, norm_forward};
use super::{Layout, expect_at_least, expect_len, simnorm, simnorm_backward};
use crate::{Error, Result};

/// What the last layer of a [`NormedMlpLayout`] computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NormedHead {
    /// `x W + b`.
    Linear,
    /// `SimNorm(LayerNorm(x W + b))` with groups of `group` values.
    SimNorm {
        /// Values per simplex (the reference: 8).
        group: usize,
    },
}

/// Mish, `x tanh(softplus(x))` (the reference's activation), from one
/// exponential: with `n = e^x (e^x + 2)`, `tanh(ln(1 + e^x)) = n / (n +
/// 2)` (libm's `tanh` and `log1p` per unit cost 80% of a plan's time).
pub fn mish(x: f32) -> f32 {
    if x > 15.0 {
        return x;
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// `d mish(x) / dx` = `t + x (1 - t^2) sigmoid(x)`, `t = tanh(softplus(x))`.
pub fn mish_grad(x: f32) -> f32 {
    if x > 15.0 {
        return 1.0;
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    let t = n / (n + 2.0);
    t + x * (1.0 - t * t) * (e / (1.0 + e))
}

/// Where a TD-MPC2 MLP's parameters are and how it computes.
#[derive(Debug, Clone, PartialEq)]
pub struct NormedMlpLayout {
    hidden: Vec<(LinearSlots, NormSlots)>,
    head: LinearSlots,
    head_norm: Option<NormSlots>,
    kind: NormedHead,
    dropout: f32,
}

/// What a forward pass of a [`NormedMlpLayout`] keeps for its backward pass.
#[derive(Debug, Clone, Default)]
pub struct NormedMlpTape {
    rows: usize,
    /// `inputs[i]`: layer `i`'s input (`inputs[hidden]`: the head's).
    inputs: Vec<Vec<f32>>,
    /// Hidden layer `i`'s LayerNorm output (Mish's input).
    pre: Vec<Vec<f32>>,
    normed: Vec<Vec<f32>>,
    rstd: Vec<Vec<f32>>,
    /// The first layer's dropout multipliers (empty: none applied).
    mask: Vec<f32>,
    head_pre: Vec<f32>,
    head_normed: Vec<f32>,
    head_rstd: Vec<f32>,
    out: Vec<f32>,
    grad: Vec<f32>,
    grad_next: Vec<f32>,
}

impl NormedMlpTape {
    /// The output of the last forward pass, `[rows, output]`.
    pub fn output(&self) -> &[f32] {
        &self.out
    }

    /// Rows of the last forward pass.
    pub fn rows(&self) -> usize {
        self.rows
    }
}

impl NormedMlpLayout {
    /// Lays out an MLP `input -> hidden.. -> output` in `layout` under
    /// `prefix`, with dropout of probability `dropout` on the first hidden
    /// layer. Refused: a zero width, a SimNorm group that does not divide
    /// the output, a dropout outside `[0, 1)`.
    pub fn new(
        input: usize,
        hidden: &[usize],
        output: usize,
        head: NormedHead,
        dropout: f32,
        prefix: &str,
        layout: &mut Layout,
    ) -> Result<Self> {
        if input == 0 || output == 0 || hidden.contains(&0) {
            return Err(Error::Config(format!(
                "{prefix}: widths must be positive (input {input}, hidden {hidden:?}, output {output})"
            )));
        }
        if let NormedHead::SimNorm { group } = head
            && (group == 0 || !output.is_multiple_of(group))
        {
            return Err(Error::Config(format!(
                "{prefix}: SimNorm groups of {group} do not divide the output {output}"
            )));
        }
        if !(0.0..1.0).contains(&dropout) {
            return Err(Error::Config(format!(
                "{prefix}: dropout {dropout} outside [0, 1)"
            )));
        }
        let linear = |layout: &mut Layout, i: usize, fan_in: usize, fan_out: usize| LinearSlots {
            weight: layout.add(format!("{prefix}.{i}.weight"), fan_in * fan_out),
            bias: layout.add(format!("{prefix}.{i}.bias"), fan_out),
            fan_in,
            fan_out,
        };
        let norm = |layout: &mut Layout, i: usize, width: usize| NormSlots {
            gamma: layout.add(format!("{prefix}.{i}.ln.weight"), width),
            beta: layout.add(format!("{prefix}.{i}.ln.bias"), width),
            width,
        };
        let mut fan_in = input;
        let mut layers = Vec::with_capacity(hidden.len());
        for (i, &h) in hidden.iter().enumerate() {
            let l = linear(layout, i, fan_in, h);
            let n = norm(layout, i, h);
            layers.push((l, n));
            fan_in = h;
        }
        let i = hidden.len();
        let head_lin = linear(layout, i, fan_in, output);
        let head_norm = match head {
            NormedHead::Linear => None,
            NormedHead::SimNorm { .. } => Some(norm(layout, i, output)),
        };
        Ok(Self {
            hidden: layers,
            head: head_lin,
            head_norm,
            kind: head,
            dropout,
        })
    }

    /// Inputs per row.
    pub fn input(&self) -> usize {
        self.hidden
            .first()
            .map_or(self.head.fan_in, |(l, _)| l.fan_in)
    }

    /// Outputs per row.
    pub fn output(&self) -> usize {
        self.head.fan_out
    }

    fn params_end(&self) -> usize {
        let mut end = self.head.bias.end.max(self.head.weight.end);
        if let Some(n) = &self.head_norm {
            end = end.max(n.beta.end);
        }
        for (l, n) in &self.hidden {
            end = end.max(l.bias.end).max(n.beta.end);
        }
        end
    }

    /// Sets every weight to a truncated normal of spread 0.02 and every
    /// bias to 0, LayerNorm scales to 1 (the reference's `weight_init`);
    /// with `zero_head` the last layer's weights start at 0 (the reference
    /// zeroes the reward's and the Q-functions' last layers).
    pub fn init(&self, params: &mut [f32], zero_head: bool, rng: &mut impl Rng) -> Result<()> {
        expect_at_least("MLP parameters", params.len(), self.params_end())?;
        // torch's trunc_normal_(std = 0.02) truncates at +-2 in absolute
        // terms, 100 spreads out: a plain normal (Box-Muller).
        let mut trunc = |w: &mut [f32]| {
            for v in w {
                let (u1, u2): (f32, f32) = (rng.random(), rng.random());
                let x = (-2.0 * u1.max(f32::MIN_POSITIVE).ln()).sqrt()
                    * (std::f32::consts::TAU * u2).cos();
                *v = 0.02 * x;
            }
        };
        for (l, n) in &self.hidden {
            trunc(&mut params[l.weight.clone()]);
            params[l.bias.clone()].fill(0.0);
            params[n.gamma.clone()].fill(1.0);
            params[n.beta.clone()].fill(0.0);
        }
        if zero_head {
            params[self.head.weight.clone()].fill(0.0);
        } else {
            trunc(&mut params[self.head.weight.clone()]);
        }
        params[self.head.bias.clone()].fill(0.0);
        if let Some(n) = &self.head_norm {
            params[n.gamma.clone()].fill(1.0);
            params[n.beta.clone()].fill(0.0);
        }
        Ok(())
    }

    /// Forward pass of `rows` rows of `x` (`[rows, input]`); dropout masks
    /// drawn from `dropout_rng` when given (training), none otherwise.
    pub fn forward(
        &self,
        params: &[f32],
        x: &[f32],
        rows: usize,
        dropout_rng: Option<&mut (dyn rand::Rng + 'static)>,
        tape: &mut NormedMlpTape,
    ) -> Result<()> {
        expect_len("MLP input", x.len(), rows * self.input())?;
        expect_at_least("MLP parameters", params.len(), self.params_end())?;
        let n = self.hidden.len();
        tape.rows = rows;
        tape.inputs.resize_with(n + 1, Vec::new);
        tape.pre.resize_with(n, Vec::new);
        tape.normed.resize_with(n, Vec::new);
        tape.rstd.resize_with(n, Vec::new);
        tape.inputs[0].clear();
        tape.inputs[0].extend_from_slice(x);
        tape.mask.clear();
        let mut dropout_rng = dropout_rng;
        for (i, (l, norm)) in self.hidden.iter().enumerate() {
            let (before, after) = tape.inputs.split_at_mut(i + 1);
            let pre = &mut tape.pre[i];
            l.forward(params, &before[i], rows, pre);
            if i == 0
                && self.dropout > 0.0
                && let Some(rng) = dropout_rng.as_deref_mut()
            {
                let keep = 1.0 / (1.0 - self.dropout);
                tape.mask.extend((0..pre.len()).map(|_| {
                    if rng.random::<f32>() < self.dropout {
                        0.0
                    } else {
                        keep
                    }
                }));
                for (v, &m) in pre.iter_mut().zip(&tape.mask) {
                    *v *= m;
                }
            }
            norm_forward(norm, params, pre, &mut tape.normed[i], &mut tape.rstd[i]);
            let y = &mut after[0];
            y.clear();
            y.extend(pre.iter().map(|&v| mish(v)));
        }
        let x = &tape.inputs[n];
        match (&self.head_norm, self.kind) {
            (Some(norm), NormedHead::SimNorm { group }) => {
                self.head.forward(params, x, rows, &mut tape.head_pre);
                norm_forward(
                    norm,
                    params,
                    &mut tape.head_pre,
                    &mut tape.head_normed,
                    &mut tape.head_rstd,
                );
                tape.out.resize(tape.head_pre.len(), 0.0);
                simnorm(&tape.head_pre, group, &mut tape.out)?;
            }
            _ => self.head.forward(params, x, rows, &mut tape.out),
        }
        Ok(())
    }

    /// Backward pass of the last forward pass in `tape` for the output
    /// gradient `dy`: parameter gradients added into `grads` when given,
    /// the input gradient written to `dx` when given.
    pub fn backward(
        &self,
        params: &[f32],
        mut grads: Option<&mut [f32]>,
        tape: &mut NormedMlpTape,
        dy: &[f32],
        dx: Option<&mut Vec<f32>>,
    ) -> Result<()> {
        let rows = tape.rows;
        let n = self.hidden.len();
        expect_at_least("MLP parameters", params.len(), self.params_end())?;
        if let Some(g) = grads.as_deref() {
            expect_at_least("MLP gradients", g.len(), self.params_end())?;
        }
        expect_len("MLP output gradient", dy.len(), rows * self.output())?;
        expect_len("MLP passes in the tape", tape.pre.len(), n)?;
        let mut g = std::mem::take(&mut tape.grad);
        let mut g_next = std::mem::take(&mut tape.grad_next);
        g.clear();
        match (&self.head_norm, self.kind) {
            (Some(norm), NormedHead::SimNorm { group }) => {
                g.resize(dy.len(), 0.0);
                simnorm_backward(&tape.out, dy, group, &mut g)?;
                norm_backward(
                    norm,
                    params,
                    grads.as_deref_mut(),
                    &mut g,
                    &tape.head_normed,
                    &tape.head_rstd,
                );
            }
            _ => g.extend_from_slice(dy),
        }
        if let Some(gr) = grads.as_deref_mut() {
            self.head.add_param_grads(gr, &tape.inputs[n], &g, rows);
        }
        let want_dx = dx.is_some();
        if n > 0 || want_dx {
            self.head.input_grad(params, &g, rows, &mut g_next);
            std::mem::swap(&mut g, &mut g_next);
        }
        for (i, (l, norm)) in self.hidden.iter().enumerate().rev() {
            for (gv, &p) in g.iter_mut().zip(&tape.pre[i]) {
                *gv *= mish_grad(p);
            }
            norm_backward(
                norm,
                params,
                grads.as_deref_mut(),
                &mut g,
                &tape.normed[i],
                &tape.rstd[i],
            );
            if i == 0 && !tape.mask.is_empty() {
                for (gv, &m) in g.iter_mut().zip(&tape.mask) {
                    *gv *= m;
                }
            }
            if let Some(gr) = grads.as_deref_mut() {
                l.add_param_grads(gr, &tape.inputs[i], &g, rows);
            }
            if i > 0 || want_dx {
                l.input_grad(params, &g, rows, &mut g_next);
                std::mem::swap(&mut g, &mut g_next);
            }
        }
        if let Some(dx) = dx {
            dx.clear();
            dx.extend_from_slice(&g);
        }
        tape.grad = g;
        tape.grad_next = g_next;
        Ok(())
    }
}

/// `members` MLPs of one shape in one parameter vector (the reference's
/// vectorised ensemble of Q-functions): member `k`'s parameters follow
/// member `k - 1`'s.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    members: Vec<NormedMlpLayout>,
}

impl Ensemble {
    /// `members` copies of the MLP [`NormedMlpLayout::new`] describes, laid
    /// out under `prefix.<k>`.
    #[expect(
        clippy::too_many_arguments,
        reason = "the MLP's arguments plus a count"
    )]
    pub fn new(
        members: usize,
        input: usize,
        hidden: &[usize],
        output: usize,
        head: NormedHead,
        dropout: f32,
        prefix: &str,
        layout: &mut Layout,
    ) -> Result<Self> {
        if members == 0 {
            return Err(Error::Config(format!("{prefix}: an empty ensemble")));
        }
        let members = (0..members)
            .map(|k| {
                NormedMlpLayout::new(
                    input,
                    hidden,
                    output,
                    head,
                    dropout,
                    &format!("{prefix}.{k}"),
                    layout,
                )
            })
            .collect::<Result<_>>()?;
        Ok(Self { members })
    }

    /// The members.
    pub fn members(&self) -> &[NormedMlpLayout] {
        &self.members
    }

    /// Members in the ensemble.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Never: an ensemble has at least one member.
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Initialises every member ([`NormedMlpLayout::init`]).
    pub fn init(&self, params: &mut [f32], zero_head: bool, rng: &mut impl Rng) -> Result<()> {
        self.members
            .iter()
            .try_for_each(|m| m.init(params, zero_head, rng))
    }

    /// Forward passes of the members `which` (indices) on the same input,
    /// one tape each (`tapes.len() >= which.len()`); dropout drawn from
    /// `dropout_rng` when given, member by member.
    pub fn forward(
        &self,
        params: &[f32],
        x: &[f32],
        rows: usize,
        which: &[usize],
        mut dropout_rng: Option<&mut (dyn rand::Rng + 'static)>,
        tapes: &mut [NormedMlpTape],
    ) -> Result<()> {
        expect_at_least("ensemble tapes", tapes.len(), which.len())?;
        for (&k, tape) in which.iter().zip(tapes.iter_mut()) {
            let m = self.members.get(k).ok_or_else(|| {
                Error::Config(format!("ensemble member {k} of {}", self.members.len()))
            })?;
            m.forward(params, x, rows, dropout_rng.as_deref_mut(), tape)?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    fn loss(y: &[f32], w: &[f32]) -> f32 {
        y.iter().zip(w).map(|(a, b)| a * b).sum()
    }

    /// Finite differences of a weighted sum of the outputs against the
    /// backward pass, for every parameter and input, with a fixed dropout
    /// mask (the same seed for every pass).
    fn check(head: NormedHead, dropout: f32) {
        let mut layout = Layout::default();
        let m = NormedMlpLayout::new(5, &[7, 6], 8, head, dropout, "m", &mut layout).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut p = vec![0.0; layout.len];
        m.init(&mut p, false, &mut rng).unwrap();
        // Larger weights than the init so that every nonlinearity bends
        // (LayerNorm scales stay near 1, the softmax unsaturated).
        for v in &mut p {
            *v += rng.random_range(-0.3..0.3);
        }
        let rows = 3;
        let x: Vec<f32> = (0..rows * 5).map(|_| rng.random_range(-1.0..1.0)).collect();
        let w: Vec<f32> = (0..rows * 8).map(|_| rng.random_range(-1.0..1.0)).collect();
        let f = |p: &[f32], x: &[f32]| {
            let mut t = NormedMlpTape::default();
            let mut r = ChaCha8Rng::seed_from_u64(9);
            m.forward(p, x, rows, Some(&mut r), &mut t).unwrap();
            loss(t.output(), &w)
        };
        let mut tape = NormedMlpTape::default();
        let mut r = ChaCha8Rng::seed_from_u64(9);
        m.forward(&p, &x, rows, Some(&mut r), &mut tape).unwrap();
        if dropout > 0.0 {
            assert!(tape.mask.contains(&0.0), "some unit dropped");
        }
        let mut grads = vec![0.0; p.len()];
        let mut dx = Vec::new();
        m.backward(&p, Some(&mut grads), &mut tape, &w, Some(&mut dx))
            .unwrap();
        let h = 1e-2f32;
        let mut worst = 0.0f32;
        for i in 0..p.len() {
            let (mut a, mut b) = (p.clone(), p.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (f(&a, &x) - f(&b, &x)) / (2.0 * h);
            worst = worst.max((fd - grads[i]).abs() / (1.0 + fd.abs()));
        }
        for i in 0..x.len() {
            let (mut a, mut b) = (x.clone(), x.clone());
            a[i] += h;
            b[i] -= h;
            let fd = (f(&p, &a) - f(&p, &b)) / (2.0 * h);
            worst = worst.max((fd - dx[i]).abs() / (1.0 + fd.abs()));
        }
        assert!(worst < 2e-2, "{head:?}: worst relative error {worst}");
    }

    #[test]
    fn gradients_match_finite_differences() {
        check(NormedHead::Linear, 0.0);
        check(NormedHead::SimNorm { group: 4 }, 0.0);
        check(NormedHead::Linear, 0.3);
    }

    #[test]
    fn mish_and_its_gradient() {
        assert!((mish(1.0) - 0.865_098_4).abs() < 1e-5);
        assert!(mish(-30.0).abs() < 1e-6 && (mish(30.0) - 30.0).abs() < 1e-4);
        for x in [-30.0f32, -3.0, -0.5, 0.0, 0.7, 4.0, 14.9, 15.1] {
            let fd = (mish(x + 1e-3) - mish(x - 1e-3)) / 2e-3;
            assert!((fd - mish_grad(x)).abs() < 2e-3, "{x}");
            let reference = x * (x.exp().ln_1p()).tanh();
            assert!((mish(x) - reference).abs() <= 1e-5 * (1.0 + x.abs()), "{x}");
        }
    }

    #[test]
    fn simnorm_head_outputs_simplices_and_bad_shapes_are_refused() {
        let mut layout = Layout::default();
        let m = NormedMlpLayout::new(
            3,
            &[4],
            8,
            NormedHead::SimNorm { group: 4 },
            0.0,
            "e",
            &mut layout,
        )
        .unwrap();
        let mut p = vec![0.0; layout.len];
        m.init(&mut p, false, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap();
        let mut t = NormedMlpTape::default();
        m.forward(&p, &[0.1, -0.2, 0.3, 1.0, 0.0, -1.0], 2, None, &mut t)
            .unwrap();
        for g in t.output().chunks(4) {
            assert!((g.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
        assert!(m.forward(&p, &[0.0; 5], 2, None, &mut t).is_err());
        let mut l = Layout::default();
        assert!(
            NormedMlpLayout::new(
                3,
                &[4],
                6,
                NormedHead::SimNorm { group: 4 },
                0.0,
                "e",
                &mut l
            )
            .is_err()
        );
        assert!(NormedMlpLayout::new(3, &[0], 6, NormedHead::Linear, 0.0, "e", &mut l).is_err());
        assert!(NormedMlpLayout::new(3, &[4], 6, NormedHead::Linear, 1.0, "e", &mut l).is_err());
        assert!(Ensemble::new(0, 3, &[4], 1, NormedHead::Linear, 0.0, "q", &mut l).is_err());
    }

    #[test]
    fn ensemble_members_have_their_own_parameters() {
        let mut layout = Layout::default();
        let e = Ensemble::new(3, 2, &[4], 1, NormedHead::Linear, 0.0, "q", &mut layout).unwrap();
        assert_eq!(e.len(), 3);
        let mut p = vec![0.0; layout.len];
        e.init(&mut p, false, &mut ChaCha8Rng::seed_from_u64(0))
            .unwrap();
        let mut tapes = vec![NormedMlpTape::default(); 3];
        e.forward(&p, &[0.5, -0.5], 1, &[0, 1, 2], None, &mut tapes)
            .unwrap();
        let outs: Vec<f32> = tapes.iter().map(|t| t.output()[0]).collect();
        assert!(outs[0] != outs[1] && outs[1] != outs[2], "{outs:?}");
        assert!(layout.slots[0].name.starts_with("q.0."));
        assert!(
            e.forward(&p, &[0.5, -0.5], 1, &[3], None, &mut tapes)
                .is_err()
        );
    }
}
