//! `ik_nearest`: the closed-form solution nearest to the current joints, or,
//! when none exists, the best configuration found by a bounded sequence of
//! convex QPs solved with clarabel.
//!
//! Each QP is a damped least-squares step on the weighted pose error `e`:
//!
//! ```text
//! minimise  |W (J dq - e)|^2 + lambda |dq|^2
//! subject   max(lower - q, -v dt) <= dq <= min(upper - q, v dt)
//! ```
//!
//! with `J` the geometric Jacobian, `W = diag(1, 1, 1, w, w, w)` (w in m/rad),
//! joint position limits and joint velocity limits `v` over one step `dt`.
//! Iterations stop when the step or the error vanishes, or after
//! `max_iterations`; the best configuration seen is returned with its
//! residuals.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Isometry3, Matrix6, Vector6};

use crate::dh::{JOINTS, Ur5, from_isometry};
use crate::ik::check_target;
use crate::{Error, Result};

/// Settings of the QP fallback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FallbackSettings {
    /// Largest number of QP steps.
    pub max_iterations: usize,
    /// Damping lambda of the least-squares step.
    pub damping: f64,
    /// Time over which one step may move the joints at their velocity limits, s.
    pub dt: f64,
    /// Weight w of rotation error against position error, m/rad.
    pub rotation_weight: f64,
    /// Stop when the weighted error falls below this.
    pub tolerance: f64,
}

impl Default for FallbackSettings {
    /// 6 steps of at most 0.1 s of joint motion each, damping 1e-4,
    /// rotation weighted 0.5 m/rad, tolerance 1e-9.
    fn default() -> Self {
        Self {
            max_iterations: 6,
            damping: 1e-4,
            dt: 0.1,
            rotation_weight: 0.5,
            tolerance: 1e-9,
        }
    }
}

impl FallbackSettings {
    /// Checks that every setting is finite and in range.
    pub fn validate(&self) -> Result<()> {
        let bad = |name, value: f64, allowed| {
            Err(Error::InvalidSetting {
                name,
                value,
                allowed,
            })
        };
        if self.max_iterations == 0 || self.max_iterations > 1000 {
            return bad("max_iterations", self.max_iterations as f64, "1 ..= 1000");
        }
        for (name, v) in [
            ("damping", self.damping),
            ("dt", self.dt),
            ("rotation_weight", self.rotation_weight),
            ("tolerance", self.tolerance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v, "finite and > 0");
            }
        }
        Ok(())
    }
}

/// The result of [`Ur5::ik_nearest`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint angles, each the 2 pi-equivalent nearest the seed within the limits.
    pub q: [f64; JOINTS],
    /// Whether `q` is a closed-form solution (`false`: the QP fallback's best).
    pub exact: bool,
    /// Distance between the achieved and the target flange position, m.
    pub position_residual: f64,
    /// Angle between the achieved and the target flange orientation, rad.
    pub rotation_residual: f64,
    /// QP steps taken (0 for an exact solution).
    pub iterations: usize,
}

fn check_joints(q: &[f64; JOINTS]) -> Result<()> {
    match q.iter().position(|v| !v.is_finite()) {
        Some(joint) => Err(Error::InvalidJoints {
            joint,
            value: q[joint],
        }),
        None => Ok(()),
    }
}

fn residuals(ur5: &Ur5, q: &[f64; JOINTS], target: &Isometry3<f64>) -> (Vector6<f64>, f64, f64) {
    let t = ur5.fk(q);
    let dp = target.translation.vector - t.translation.vector;
    let dr = (target.rotation * t.rotation.inverse()).scaled_axis();
    let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
    (e, dp.norm(), dr.norm())
}

impl Ur5 {
    /// The IK solution closest to `seed` (joint-space distance with
    /// wrap-around, each joint taking its 2 pi-equivalent nearest the seed
    /// within the limits). At a wrist singularity q6 keeps the seed's value.
    ///
    /// When no closed-form solution exists, the QP fallback (default
    /// [`FallbackSettings`]) returns its best configuration with
    /// `exact = false` and its residuals; the caller decides from those
    /// whether that counts as a failure. Errors only for invalid input.
    pub fn ik_nearest(&self, target: &Isometry3<f64>, seed: &[f64; JOINTS]) -> Result<IkSolution> {
        self.ik_nearest_with(target, seed, &FallbackSettings::default())
    }

    /// [`Ur5::ik_nearest`] with explicit fallback settings.
    pub fn ik_nearest_with(
        &self,
        target: &Isometry3<f64>,
        seed: &[f64; JOINTS],
        settings: &FallbackSettings,
    ) -> Result<IkSolution> {
        check_target(target)?;
        check_joints(seed)?;
        settings.validate()?;
        let sols = self.solve(&from_isometry(target), Some(seed[5]));
        let mut best: Option<([f64; JOINTS], f64)> = None;
        for s in &sols {
            let mut q = [0.0; JOINTS];
            let mut dist = 0.0;
            let mut ok = true;
            for i in 0..JOINTS {
                match self.limits.nearest_equivalent(i, s[i], seed[i]) {
                    Some(v) => {
                        q[i] = v;
                        dist += (v - seed[i]).powi(2);
                    }
                    None => ok = false,
                }
            }
            if ok && best.is_none_or(|(_, d)| dist < d) {
                best = Some((q, dist));
            }
        }
        if let Some((q, _)) = best {
            let (_, position_residual, rotation_residual) = residuals(self, &q, target);
            return Ok(IkSolution {
                q,
                exact: true,
                position_residual,
                rotation_residual,
                iterations: 0,
            });
        }
        Ok(self.qp_fallback(target, seed, settings))
    }

    /// The bounded sequence of damped least-squares QPs (module docs).
    pub(crate) fn qp_fallback(
        &self,
        target: &Isometry3<f64>,
        seed: &[f64; JOINTS],
        settings: &FallbackSettings,
    ) -> IkSolution {
        let lim = &self.limits;
        let q0: [f64; JOINTS] = std::array::from_fn(|i| seed[i].clamp(lim.lower[i], lim.upper[i]));
        let mut q = q0;
        let w = settings.rotation_weight;
        let weights = Vector6::new(1.0, 1.0, 1.0, w, w, w);
        let cost = |e: &Vector6<f64>| e.component_mul(&weights).norm();
        let (mut e, mut dp, mut dr) = residuals(self, &q, target);
        let mut best = (q, cost(&e), dp, dr);
        let mut iterations = 0;
        let qp_settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(50)
            // A 6-variable step needs no equilibration, and 1e-7 is far finer
            // than the 0.1 m / 0.05 rad at which the environment judges failure.
            .equilibrate_enable(false)
            .tol_gap_abs(1e-7)
            .tol_gap_rel(1e-7)
            .tol_feas(1e-7)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .build()
            .expect("static clarabel settings are valid");
        // A = [I; -I], 12 x 6, in CSC: column j has +1 at row j and -1 at row 6 + j.
        let a = CscMatrix::new(
            2 * JOINTS,
            JOINTS,
            (0..=JOINTS).map(|j| 2 * j).collect(),
            (0..JOINTS).flat_map(|j| [j, JOINTS + j]).collect(),
            (0..JOINTS).flat_map(|_| [1.0, -1.0]).collect(),
        );
        let cones = [SupportedConeT::NonnegativeConeT(2 * JOINTS)];
        let jw = Matrix6::from_diagonal(&weights.component_mul(&weights));
        // One solver for the whole sequence: the sparsity never changes, so
        // later steps only update P, q and b and skip the symbolic setup.
        let mut solver: Option<DefaultSolver<f64>> = None;
        let mut previous_cost = best.1;
        while iterations < settings.max_iterations && best.1 > settings.tolerance {
            iterations += 1;
            let j = self.jacobian(&q);
            let h = j.transpose() * jw * j + Matrix6::identity() * settings.damping;
            let g = -(j.transpose() * jw * e);
            // Upper triangle of H, column by column (21 values).
            let mut p_values = [0.0; 21];
            let mut k = 0;
            for c in 0..JOINTS {
                for r in 0..=c {
                    p_values[k] = h[(r, c)];
                    k += 1;
                }
            }
            let mut b = [0.0; 2 * JOINTS];
            for i in 0..JOINTS {
                let step = lim.velocity[i] * settings.dt;
                b[i] = (lim.upper[i] - q[i]).min(step).max(0.0);
                b[JOINTS + i] = (q[i] - lim.lower[i]).min(step).max(0.0);
            }
            let updated = match solver.as_mut() {
                Some(s) => {
                    s.update_P(&p_values.to_vec()).is_ok()
                        && s.update_q(&g.as_slice().to_vec()).is_ok()
                        && s.update_b(&b.to_vec()).is_ok()
                }
                None => false,
            };
            if !updated {
                let colptr: Vec<usize> = (0..=JOINTS).map(|c| c * (c + 1) / 2).collect();
                let rowval: Vec<usize> = (0..JOINTS).flat_map(|c| 0..=c).collect();
                let p = CscMatrix::new(JOINTS, JOINTS, colptr, rowval, p_values.to_vec());
                match DefaultSolver::new(&p, g.as_slice(), &a, &b, &cones, qp_settings.clone()) {
                    Ok(s) => solver = Some(s),
                    Err(_) => break,
                }
            }
            let Some(s) = solver.as_mut() else { break };
            s.solve();
            if !matches!(
                s.solution.status,
                SolverStatus::Solved | SolverStatus::AlmostSolved
            ) {
                break;
            }
            let dq = &s.solution.x;
            if dq.iter().any(|v| !v.is_finite()) {
                break;
            }
            let mut step_norm = 0.0;
            for i in 0..JOINTS {
                q[i] = (q[i] + dq[i]).clamp(lim.lower[i], lim.upper[i]);
                step_norm += dq[i] * dq[i];
            }
            (e, dp, dr) = residuals(self, &q, target);
            let c = cost(&e);
            if c < best.1 {
                best = (q, c, dp, dr);
            }
            // Converged (or stuck against the reach or the limits): a step
            // that no longer improves the cost by 0.01% ends the sequence.
            if step_norm.sqrt() < 1e-10 || c > previous_cost * (1.0 - 1e-4) {
                break;
            }
            previous_cost = c;
        }
        IkSolution {
            q: best.0,
            exact: false,
            position_residual: best.2,
            rotation_residual: best.3,
            iterations,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn nearest_exact_solution_is_the_seed_branch() {
        let ur5 = Ur5::default();
        let q = [0.4, -1.2, 1.1, -0.8, 1.3, 0.2];
        let sol = ur5
            .ik_nearest(&ur5.fk(&q), &[0.41, -1.19, 1.12, -0.8, 1.28, 0.21])
            .expect("valid");
        assert!(sol.exact);
        assert!(sol.q.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-9));
        // A seed 2 pi away on joint 1 picks the equivalent near it.
        let seed = [0.4 - std::f64::consts::TAU, -1.2, 1.1, -0.8, 1.3, 0.2];
        let sol = ur5.ik_nearest(&ur5.fk(&q), &seed).expect("valid");
        assert!((sol.q[0] - seed[0]).abs() < 1e-9);
    }

    #[test]
    fn unreachable_target_falls_back_to_a_close_approximation() {
        let ur5 = Ur5::default();
        let q = [0.2, -0.6, 0.3, -1.0, 1.4, 0.0];
        let reachable = ur5.fk(&q);
        // Push the target 3 cm beyond the reach along the arm's extension.
        let far = Isometry3::from_parts(
            Translation3::from(reachable.translation.vector * 1.4),
            reachable.rotation,
        );
        assert!(ur5.ik(&far).is_empty(), "test target must be unreachable");
        let sol = ur5.ik_nearest(&far, &q).expect("valid input");
        assert!(!sol.exact);
        assert!(sol.iterations >= 1);
        let start = (far.translation.vector - reachable.translation.vector).norm();
        assert!(
            sol.position_residual < start,
            "{} !< {start}",
            sol.position_residual
        );
        assert!(ur5.limits().contains(&sol.q));
        for (i, (got, start)) in sol.q.iter().zip(&q).enumerate() {
            let max_step = ur5.limits().velocity[i] * 0.1 * sol.iterations as f64;
            assert!(
                (got - start).abs() <= max_step + 1e-9,
                "joint {i} moved too far"
            );
        }
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let ur5 = Ur5::default();
        let ok = ur5.fk(&[0.1; 6]);
        let mut nan = ok;
        nan.translation.vector.x = f64::NAN;
        assert!(matches!(
            ur5.ik_nearest(&nan, &[0.0; 6]),
            Err(Error::InvalidTarget(_))
        ));
        assert!(ur5.try_ik(&nan).is_err());
        assert!(ur5.ik(&nan).is_empty());
        let skew = Isometry3::from_parts(
            ok.translation,
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(1.0, 0.5, 0.0, 0.0)),
        );
        let err = ur5
            .ik_nearest(&skew, &[0.0; 6])
            .expect_err("not orthonormal");
        assert!(err.to_string().contains("orthonormal"), "{err}");
        let mut seed = [0.0; 6];
        seed[3] = f64::INFINITY;
        assert!(matches!(
            ur5.ik_nearest(&ok, &seed),
            Err(Error::InvalidJoints { joint: 3, .. })
        ));
        let bad = FallbackSettings {
            dt: -1.0,
            ..FallbackSettings::default()
        };
        assert!(ur5.ik_nearest_with(&ok, &[0.0; 6], &bad).is_err());
    }
}
