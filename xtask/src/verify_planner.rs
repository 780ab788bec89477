//! `cargo xtask verify cem-toy`: CEM finds the optimal first action of a
//! scalar linear-quadratic problem over several horizons and starts.

use mm_planner::toy::{Idle, Toy, optimal_first_action};
use mm_planner::{Cem, CemConfig};

/// Largest allowed gap between the planned and the optimal first action.
const TOLERANCE: f32 = 0.05;

pub(crate) fn cem_toy() -> Result<(), String> {
    // More candidates and iterations than the paper's defaults, so that
    // the check measures the search's correctness, not its budget.
    let config = CemConfig {
        candidates: 500,
        elites: 50,
        iterations: 25,
        min_std: 0.01,
        max_std: 1.0,
        gamma: 1.0,
        ..CemConfig::default()
    };
    println!(
        "CEM (L 500, K 50, 25 iterations) on x' = x + 0.5 a, reward -(x'^2 + 0.01 a^2), an actor proposing 0, no value at the horizon; 5 seeds per case"
    );
    println!("| x | H | optimal a_0 | planned a_0 (worst of 5 seeds) | gap |");
    println!("|---|---|---|---|---|");
    let mut worst_gap = 0.0f32;
    for (x, horizon) in [(0.4f32, 1usize), (-0.4, 2), (0.3, 4), (-0.25, 8), (0.1, 8)] {
        let want = optimal_first_action(f64::from(x), horizon) as f32;
        let mut worst = (0.0f32, want);
        for seed in 0..5 {
            let mut toy = Toy::new(vec![x]);
            let mut cem = Cem::new(config, 1, seed).map_err(|e| e.to_string())?;
            let mut out = [0.0];
            let real = mm_core::ObsBatch::from_parts(mm_planner::toy::spec(), vec![], vec![x])
                .map_err(|e| e.to_string())?;
            let outcome = cem
                .plan_env(&mut toy, &mut Idle, 0, &real, horizon, &mut out)
                .map_err(|e| e.to_string())?;
            if outcome != mm_planner::PlanOutcome::Planned {
                return Err(format!("x = {x}, H = {horizon}: no finite imagined return"));
            }
            let gap = (out[0] - want).abs();
            if gap >= worst.0 {
                worst = (gap, out[0]);
            }
        }
        println!(
            "| {x} | {horizon} | {want:.4} | {:.4} | {:.4} |",
            worst.1, worst.0
        );
        worst_gap = worst_gap.max(worst.0);
    }
    if worst_gap <= TOLERANCE {
        Ok(())
    } else {
        Err(format!("largest gap {worst_gap:.4} > {TOLERANCE}"))
    }
}
