//! SAC on `mm_nn::cpu`: the same networks, losses and update order as the
//! burn learner, on flat buffers.

use mm_nn::cpu::{Adam, EncoderLayout, EncoderTape, Layout, MlpLayout, MlpTape, polyak_flat};
use mm_nn::{LOG_STD_MAX, LOG_STD_MIN, MapEncoderConfig, MlpConfig, OptimizerConfig};

use crate::Result;
use crate::nets::{Actor, Critic, LogAlpha};
use crate::sac::{SacConfig, UpdateReport};

/// The actor's parameters: its encoder, then its head.
#[derive(Debug, Clone)]
pub(crate) struct ActorNet {
    pub(crate) layout: Layout,
    pub(crate) encoder: EncoderLayout,
    pub(crate) head: MlpLayout,
}

/// The critic's parameters: the shared encoder, then the two heads.
#[derive(Debug, Clone)]
pub(crate) struct CriticNet {
    pub(crate) layout: Layout,
    pub(crate) encoder: EncoderLayout,
    pub(crate) q1: MlpLayout,
    pub(crate) q2: MlpLayout,
}

impl ActorNet {
    fn new(enc: &MapEncoderConfig, hidden: &[usize], action_dim: usize) -> Result<Self> {
        let mut layout = Layout::default();
        let encoder = EncoderLayout::new(enc, "actor.encoder", &mut layout)?;
        let head = MlpLayout::new(
            &MlpConfig::new(enc.output, hidden, 2 * action_dim),
            false,
            "actor.head",
            &mut layout,
        )?;
        Ok(Self {
            layout,
            encoder,
            head,
        })
    }

    pub(crate) fn read_burn(&self, actor: &Actor) -> Result<Vec<f32>> {
        let mut p = vec![0.0; self.layout.len];
        mm_nn::cpu::encoder_from_burn(&actor.encoder, &self.encoder, &mut p)?;
        mm_nn::cpu::mlp_from_burn(&actor.head, &self.head, &mut p)?;
        Ok(p)
    }

    pub(crate) fn to_burn(&self, mut actor: Actor, p: &[f32]) -> Actor {
        actor.encoder = mm_nn::cpu::encoder_to_burn(actor.encoder, &self.encoder, p);
        actor.head = mm_nn::cpu::mlp_to_burn(actor.head, &self.head, p);
        actor
    }
}

impl CriticNet {
    fn new(
        enc: &MapEncoderConfig,
        hidden: &[usize],
        action_dim: usize,
        layer_norm: bool,
    ) -> Result<Self> {
        let mut layout = Layout::default();
        let encoder = EncoderLayout::new(enc, "critic.encoder", &mut layout)?;
        let head = MlpConfig {
            layer_norm,
            ..MlpConfig::new(enc.output + action_dim, hidden, 1)
        };
        let q1 = MlpLayout::new(&head, false, "critic.q1", &mut layout)?;
        let q2 = MlpLayout::new(&head, false, "critic.q2", &mut layout)?;
        Ok(Self {
            layout,
            encoder,
            q1,
            q2,
        })
    }

    pub(crate) fn read_burn(&self, critic: &Critic) -> Result<Vec<f32>> {
        let mut p = vec![0.0; self.layout.len];
        mm_nn::cpu::encoder_from_burn(&critic.encoder, &self.encoder, &mut p)?;
        mm_nn::cpu::mlp_from_burn(&critic.q1, &self.q1, &mut p)?;
        mm_nn::cpu::mlp_from_burn(&critic.q2, &self.q2, &mut p)?;
        Ok(p)
    }

    pub(crate) fn to_burn(&self, mut critic: Critic, p: &[f32]) -> Critic {
        critic.encoder = mm_nn::cpu::encoder_to_burn(critic.encoder, &self.encoder, p);
        critic.q1 = mm_nn::cpu::mlp_to_burn(critic.q1, &self.q1, p);
        critic.q2 = mm_nn::cpu::mlp_to_burn(critic.q2, &self.q2, p);
        critic
    }
}

/// Forward-pass buffers, reused between calls.
#[derive(Debug, Default)]
pub(crate) struct Work {
    actor_enc: EncoderTape,
    actor_head: MlpTape,
    critic_enc: EncoderTape,
    q1: MlpTape,
    q2: MlpTape,
    q_in: Vec<f32>,
    grads: Vec<f32>,
    dx1: Vec<f32>,
    dx2: Vec<f32>,
    dhead: Vec<f32>,
    dfeat: Vec<f32>,
    sample: Squashed,
}

/// A tanh-squashed Gaussian sample and what its backward pass needs.
#[derive(Debug, Default)]
pub(crate) struct Squashed {
    pub(crate) action: Vec<f32>,
    pub(crate) log_prob: Vec<f32>,
    std: Vec<f32>,
    tanh_raw: Vec<f32>,
}

/// `head` `[rows, 2 d]` = `[mean, raw log-std]` and `noise` `[rows, d]` to
/// the sample, exactly as [`mm_nn::squashed_gaussian`].
pub(crate) fn squash(head: &[f32], noise: &[f32], d: usize, out: &mut Squashed) {
    let rows = noise.len() / d;
    let half = 0.5 * (LOG_STD_MAX - LOG_STD_MIN);
    let c = 0.5 * (2.0 * std::f32::consts::PI).ln();
    out.action.clear();
    out.log_prob.clear();
    out.std.clear();
    out.tanh_raw.clear();
    for r in 0..rows {
        let (mean, raw) = head[r * 2 * d..][..2 * d].split_at(d);
        let mut lp = 0.0;
        for j in 0..d {
            let t = raw[j].tanh();
            let log_std = (t + 1.0) * half + LOG_STD_MIN;
            let std = log_std.exp();
            let e = noise[r * d + j];
            let u = mean[j] + std * e;
            let gauss = -0.5 * e * e - log_std - c;
            let softplus = (-2.0 * u).max(0.0) + (-(2.0 * u).abs()).exp().ln_1p();
            let jacobian = 2.0 * (std::f32::consts::LN_2 - u - softplus);
            lp += gauss - jacobian;
            out.action.push(u.tanh());
            out.std.push(std);
            out.tanh_raw.push(t);
        }
        out.log_prob.push(lp);
    }
}

/// The head gradient `[rows, 2 d]` of a sample for action gradients
/// `da` `[rows, d]` and log-probability gradients `dlp` `[rows]`.
fn squash_backward(
    s: &Squashed,
    noise: &[f32],
    da: &[f32],
    dlp: &[f32],
    d: usize,
    dhead: &mut Vec<f32>,
) {
    let rows = dlp.len();
    let half = 0.5 * (LOG_STD_MAX - LOG_STD_MIN);
    dhead.clear();
    dhead.resize(rows * 2 * d, 0.0);
    for r in 0..rows {
        for j in 0..d {
            let i = r * d + j;
            let a = s.action[i];
            // d log pi / du = 2 tanh(u) (the Jacobian term); da / du = 1 - a^2.
            let du = da[i] * (1.0 - a * a) + dlp[r] * 2.0 * a;
            let dlog_std = du * s.std[i] * noise[i] - dlp[r];
            dhead[r * 2 * d + j] = du;
            dhead[r * 2 * d + d + j] = dlog_std * half * (1.0 - s.tanh_raw[i] * s.tanh_raw[i]);
        }
    }
}

/// `[features, actions]` rows.
fn concat(features: &[f32], f: usize, actions: &[f32], d: usize, out: &mut Vec<f32>) {
    out.clear();
    for (fr, ar) in features.chunks_exact(f).zip(actions.chunks_exact(d)) {
        out.extend_from_slice(fr);
        out.extend_from_slice(ar);
    }
}

/// SAC's state on the CPU path.
#[derive(Debug)]
pub(crate) struct CpuSac {
    pub(crate) actor_net: ActorNet,
    pub(crate) critic_net: CriticNet,
    pub(crate) actor: Vec<f32>,
    pub(crate) critic: Vec<f32>,
    pub(crate) target: Vec<f32>,
    pub(crate) log_alpha: f32,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    alpha_layout: Layout,
    work: Work,
}

/// The inputs of one update, maps unpacked to floats.
pub(crate) struct Inputs<'a> {
    pub(crate) maps: &'a [f32],
    pub(crate) states: &'a [f32],
    pub(crate) next_maps: &'a [f32],
    pub(crate) next_states: &'a [f32],
    pub(crate) actions: &'a [f32],
    pub(crate) rewards: &'a [f32],
    pub(crate) terminals: &'a [f32],
    pub(crate) horizons: &'a [f32],
    pub(crate) noise_next: &'a [f32],
    pub(crate) noise_pi: &'a [f32],
    /// Rows that are demonstrations (the behaviour-cloning term's rows).
    pub(crate) demo_rows: std::ops::Range<usize>,
}

impl CpuSac {
    /// The networks of `actor`, `critic`, `target`, `log_alpha` on the
    /// CPU path with fresh optimisers.
    pub(crate) fn new(
        config: &SacConfig,
        actor: &Actor,
        critic: &Critic,
        target: &Critic,
        log_alpha: &LogAlpha,
    ) -> Result<Self> {
        let actor_net = ActorNet::new(&config.encoder, &config.hidden, config.action_dim)?;
        let critic_net = CriticNet::new(
            &config.encoder,
            &config.hidden,
            config.action_dim,
            config.critic_layer_norm,
        )?;
        let opt = OptimizerConfig {
            grad_clip: config.grad_clip,
            clip_norm: config.clip_norm,
            ..OptimizerConfig::adam(config.lr)
        };
        let mut alpha_layout = Layout::default();
        alpha_layout.add("log_alpha", 1);
        Ok(Self {
            actor: actor_net.read_burn(actor)?,
            critic: critic_net.read_burn(critic)?,
            target: critic_net.read_burn(target)?,
            log_alpha: log_alpha
                .value
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .ok()
                .and_then(|v| v.first().copied())
                .unwrap_or(0.0),
            actor_opt: Adam::new(opt, actor_net.layout.len)?,
            critic_opt: Adam::new(opt, critic_net.layout.len)?,
            alpha_opt: Adam::new(opt, 1)?,
            alpha_layout,
            actor_net,
            critic_net,
            work: Work::default(),
        })
    }

    /// The actor's head output `[rows, 2 d]` into `out`.
    pub(crate) fn policy_head(
        &mut self,
        maps: &[f32],
        states: &[f32],
        rows: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let w = &mut self.work;
        self.actor_net
            .encoder
            .forward(&self.actor, maps, states, rows, &mut w.actor_enc)?;
        self.actor_net
            .head
            .forward(&self.actor, w.actor_enc.output(), rows, &mut w.actor_head)?;
        out.clear();
        out.extend_from_slice(w.actor_head.output());
        Ok(())
    }

    /// `min(Q1, Q2)` per row of the online critic into `out`.
    pub(crate) fn q_min(
        &mut self,
        maps: &[f32],
        states: &[f32],
        actions: &[f32],
        rows: usize,
        d: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        q_min(
            &self.critic_net,
            &self.critic,
            &mut self.work,
            [maps, states, actions],
            rows,
            d,
        )?;
        out.clear();
        out.extend(
            self.work
                .q1
                .output()
                .iter()
                .zip(self.work.q2.output())
                .map(|(a, b)| a.min(*b)),
        );
        Ok(())
    }

    /// One update, in the burn learner's order: target, critic step,
    /// actor step on the updated critic's features, temperature step,
    /// target blend.
    pub(crate) fn update(
        &mut self,
        cfg: &SacConfig,
        target_entropy: f32,
        x: &Inputs<'_>,
        step: u64,
    ) -> Result<UpdateReport> {
        let n = x.rewards.len();
        let d = cfg.action_dim;
        let f = self.critic_net.encoder.output();
        let alpha = self.log_alpha.exp();
        let w = &mut self.work;
        let (an, cn) = (&self.actor_net, &self.critic_net);

        // Target: y = r + gamma^k (1 - d) (min Q'(o', a') - alpha log pi(a'|o'))
        // for a k-step transition.
        an.encoder
            .forward(&self.actor, x.next_maps, x.next_states, n, &mut w.actor_enc)?;
        an.head
            .forward(&self.actor, w.actor_enc.output(), n, &mut w.actor_head)?;
        squash(w.actor_head.output(), x.noise_next, d, &mut w.sample);
        let next_action = std::mem::take(&mut w.sample.action);
        q_min(
            cn,
            &self.target,
            w,
            [x.next_maps, x.next_states, &next_action],
            n,
            d,
        )?;
        w.sample.action = next_action;
        let y: Vec<f32> = (0..n)
            .map(|i| {
                let q = w.q1.output()[i].min(w.q2.output()[i]);
                let soft = q - w.sample.log_prob[i] * alpha;
                x.rewards[i] + (1.0 - x.terminals[i]) * soft * cfg.gamma.powf(x.horizons[i])
            })
            .collect();

        // Critic.
        q_min(cn, &self.critic, w, [x.maps, x.states, x.actions], n, d)?;
        let (q1, q2) = (w.q1.output(), w.q2.output());
        let q_mean = q1.iter().sum::<f32>() / n as f32;
        let mut loss = 0.0f32;
        let mut dq1 = Vec::with_capacity(n);
        let mut dq2 = Vec::with_capacity(n);
        for i in 0..n {
            let (l1, s1) = cfg.critic_loss.value_and_slope(q1[i] - y[i]);
            let (l2, s2) = cfg.critic_loss.value_and_slope(q2[i] - y[i]);
            loss += l1 + l2;
            dq1.push(s1 / n as f32);
            dq2.push(s2 / n as f32);
        }
        // Mse: 0.5 (mean e1^2 + mean e2^2); Huber: mean h(e1) + mean h(e2).
        let critic_loss = loss / n as f32;
        if !critic_loss.is_finite() {
            return Err(mm_nn::Error::NotFinite {
                what: format!("critic loss ({critic_loss})"),
                step,
            }
            .into());
        }
        w.grads.clear();
        w.grads.resize(cn.layout.len, 0.0);
        cn.q1.backward(
            &self.critic,
            Some(&mut w.grads),
            &mut w.q1,
            &dq1,
            Some(&mut w.dx1),
        )?;
        cn.q2.backward(
            &self.critic,
            Some(&mut w.grads),
            &mut w.q2,
            &dq2,
            Some(&mut w.dx2),
        )?;
        w.dfeat.clear();
        for (r1, r2) in w.dx1.chunks_exact(f + d).zip(w.dx2.chunks_exact(f + d)) {
            w.dfeat
                .extend(r1[..f].iter().zip(&r2[..f]).map(|(a, b)| a + b));
        }
        cn.encoder
            .backward(&self.critic, &mut w.grads, &mut w.critic_enc, &w.dfeat)?;
        self.critic_opt
            .step("critic", &cn.layout, &mut self.critic, &mut w.grads)?;

        // Actor, on the updated critic's features (no gradient into them).
        cn.encoder
            .forward(&self.critic, x.maps, x.states, n, &mut w.critic_enc)?;
        an.encoder
            .forward(&self.actor, x.maps, x.states, n, &mut w.actor_enc)?;
        an.head
            .forward(&self.actor, w.actor_enc.output(), n, &mut w.actor_head)?;
        // Q-filter (Nair et al. 2018): min Q(o, a_demo) on the demonstration
        // rows under the updated critic, compared below with min Q(o, a_pi).
        let rows = x.demo_rows.clone();
        let q_demo: Vec<f32> = if cfg.bc_alpha.is_some() && cfg.bc_q_filter && !rows.is_empty() {
            let m = rows.len();
            concat(
                &w.critic_enc.output()[rows.start * f..rows.end * f],
                f,
                &x.actions[rows.start * d..rows.end * d],
                d,
                &mut w.q_in,
            );
            cn.q1.forward(&self.critic, &w.q_in, m, &mut w.q1)?;
            cn.q2.forward(&self.critic, &w.q_in, m, &mut w.q2)?;
            (0..m)
                .map(|i| w.q1.output()[i].min(w.q2.output()[i]))
                .collect()
        } else {
            Vec::new()
        };
        squash(w.actor_head.output(), x.noise_pi, d, &mut w.sample);
        concat(w.critic_enc.output(), f, &w.sample.action, d, &mut w.q_in);
        cn.q1.forward(&self.critic, &w.q_in, n, &mut w.q1)?;
        cn.q2.forward(&self.critic, &w.q_in, n, &mut w.q2)?;
        let (q1, q2) = (w.q1.output(), w.q2.output());
        let mut actor_loss = 0.0f32;
        for i in 0..n {
            actor_loss += w.sample.log_prob[i] * alpha - q1[i].min(q2[i]);
        }
        actor_loss /= n as f32;
        // TD3+BC on the demonstration rows: (mean |Q| / bc_alpha) * mean
        // (tanh(mu) - a_demo)^2, the coefficient held constant; `dmu` is
        // its gradient on the rows' means, added after `squash_backward`.
        let mut dmu = Vec::new();
        let mut bc_kept = None;
        if let Some(bc_alpha) = cfg.bc_alpha
            && !x.demo_rows.is_empty()
        {
            let q_abs = (0..n).map(|i| q1[i].min(q2[i]).abs()).sum::<f32>() / n as f32;
            let coef = q_abs / bc_alpha;
            let head = w.actor_head.output();
            let m = (x.demo_rows.len() * d) as f32;
            let mut loss = 0.0f32;
            let mut kept = 0usize;
            for (k, r) in x.demo_rows.clone().enumerate() {
                // Without the filter every row is cloned; with it, a row
                // whose demonstrated action the critic does not rank above
                // the policy's own sample adds nothing (its gradient 0).
                let keep = q_demo.is_empty() || q_demo[k] > q1[r].min(q2[r]);
                kept += usize::from(keep);
                for j in 0..d {
                    let t = head[r * 2 * d + j].tanh();
                    let e = t - x.actions[r * d + j];
                    if keep {
                        loss += e * e;
                        dmu.push(coef * 2.0 * e * (1.0 - t * t) / m);
                    } else {
                        dmu.push(0.0);
                    }
                }
            }
            actor_loss += coef * loss / m;
            bc_kept = Some(kept as f32 / x.demo_rows.len() as f32);
        }
        if !actor_loss.is_finite() {
            return Err(mm_nn::Error::NotFinite {
                what: format!("actor loss ({actor_loss})"),
                step,
            }
            .into());
        }
        // The smaller head carries the gradient (burn's min_pair: the first
        // on ties).
        for i in 0..n {
            let first = q1[i] <= q2[i];
            dq1[i] = if first { -1.0 / n as f32 } else { 0.0 };
            dq2[i] = if first { 0.0 } else { -1.0 / n as f32 };
        }
        cn.q1
            .backward(&self.critic, None, &mut w.q1, &dq1, Some(&mut w.dx1))?;
        cn.q2
            .backward(&self.critic, None, &mut w.q2, &dq2, Some(&mut w.dx2))?;
        let mut da = Vec::with_capacity(n * d);
        for (r1, r2) in w.dx1.chunks_exact(f + d).zip(w.dx2.chunks_exact(f + d)) {
            da.extend(r1[f..].iter().zip(&r2[f..]).map(|(a, b)| a + b));
        }
        let dlp = vec![alpha / n as f32; n];
        squash_backward(&w.sample, x.noise_pi, &da, &dlp, d, &mut w.dhead);
        for (r, g) in x.demo_rows.clone().zip(dmu.chunks_exact(d)) {
            for (dh, g) in w.dhead[r * 2 * d..r * 2 * d + d].iter_mut().zip(g) {
                *dh += g;
            }
        }
        w.grads.clear();
        w.grads.resize(an.layout.len, 0.0);
        an.head.backward(
            &self.actor,
            Some(&mut w.grads),
            &mut w.actor_head,
            &w.dhead,
            Some(&mut w.dfeat),
        )?;
        an.encoder
            .backward(&self.actor, &mut w.grads, &mut w.actor_enc, &w.dfeat)?;
        self.actor_opt
            .step("actor", &an.layout, &mut self.actor, &mut w.grads)?;

        // Temperature: minimise -log alpha (log pi + target entropy).
        let mean_lp = w.sample.log_prob.iter().sum::<f32>() / n as f32;
        let mut la = [self.log_alpha];
        let mut g = [-(mean_lp + target_entropy)];
        self.alpha_opt
            .step("temperature", &self.alpha_layout, &mut la, &mut g)?;
        self.log_alpha = la[0];

        polyak_flat(&mut self.target, &self.critic, cfg.tau);
        Ok(UpdateReport {
            critic_loss,
            actor_loss,
            alpha: self.log_alpha.exp(),
            entropy: -mean_lp,
            q_mean,
            bc_kept,
        })
    }
}

/// Both heads of `critic` at `params` on `[maps, states, actions]`; the
/// values are `w.q1.output()`, `w.q2.output()`.
fn q_min(
    net: &CriticNet,
    params: &[f32],
    w: &mut Work,
    [maps, states, actions]: [&[f32]; 3],
    n: usize,
    d: usize,
) -> Result<()> {
    net.encoder
        .forward(params, maps, states, n, &mut w.critic_enc)?;
    concat(
        w.critic_enc.output(),
        net.encoder.output(),
        actions,
        d,
        &mut w.q_in,
    );
    net.q1.forward(params, &w.q_in, n, &mut w.q1)?;
    net.q2.forward(params, &w.q_in, n, &mut w.q2)?;
    Ok(())
}

impl CpuSac {
    /// The flat parameters, the temperature and the three Adams' moments.
    pub(crate) fn save_state(&self, prefix: &str, state: &mut mm_core::State) {
        use mm_core::state::{Array, key};
        state.put(key(prefix, "actor"), Array::F32(self.actor.clone()));
        state.put(key(prefix, "critic"), Array::F32(self.critic.clone()));
        state.put(key(prefix, "target"), Array::F32(self.target.clone()));
        state.put(key(prefix, "log_alpha"), Array::F32(vec![self.log_alpha]));
        self.actor_opt.save_state(&key(prefix, "actor_opt"), state);
        self.critic_opt
            .save_state(&key(prefix, "critic_opt"), state);
        self.alpha_opt.save_state(&key(prefix, "alpha_opt"), state);
    }

    /// Restores what [`CpuSac::save_state`] wrote (the same sizes).
    pub(crate) fn load_state(
        &mut self,
        prefix: &str,
        state: &mm_core::State,
    ) -> mm_core::Result<()> {
        use mm_core::state::key;
        state.copy_f32s(&key(prefix, "actor"), &mut self.actor)?;
        state.copy_f32s(&key(prefix, "critic"), &mut self.critic)?;
        state.copy_f32s(&key(prefix, "target"), &mut self.target)?;
        let mut log_alpha = [0.0f32];
        state.copy_f32s(&key(prefix, "log_alpha"), &mut log_alpha)?;
        self.log_alpha = log_alpha[0];
        self.actor_opt
            .load_state(&key(prefix, "actor_opt"), state)?;
        self.critic_opt
            .load_state(&key(prefix, "critic_opt"), state)?;
        self.alpha_opt.load_state(&key(prefix, "alpha_opt"), state)
    }
}
