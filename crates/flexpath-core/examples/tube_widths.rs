//! How wide a tube around each edge of a plan the collision certificate can carry, against how
//! far the executor's smoothing moves the reference from the chords (issue 22, part 1).
//!
//! `cargo run --release -p flexpath-core --example tube_widths -- PLAN.fxp`
//!
//! For every kept node and each of its successors: the widest joint-space tube around the
//! chord that the bound of COLLISION.md section 5 certifies to keep the plan's clearance
//! ([`flexpath_core::collision::Checker::edge_tube_rad`], up to 0.3 rad), as quantiles.

use flexpath_core::collision::Checker;
use flexpath_core::plan::{Plan, NO_NODE};
use flexpath_core::RobotModel;
use rayon::prelude::*;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let file = std::env::args()
        .nth(1)
        .ok_or("usage: tube_widths PLAN.fxp")?;
    let plan = Plan::from_bytes(&std::fs::read(&file)?)?;
    let setup = plan
        .collision
        .as_ref()
        .ok_or("the plan was made without collision checking")?
        .setup()?;
    let model = RobotModel::new(plan.robot.clone())?;
    let checker = Checker::new(&model, setup.scene.as_ref(), setup.options)?;
    let t = std::time::Instant::now();
    let records: Vec<_> = plan
        .nodes
        .par_iter()
        .map(|n| checker.record(&n.q))
        .collect();
    let w = (2 * plan.d + 1).max(1) as usize;
    let mut tubes: Vec<f64> = (0..plan.nodes.len())
        .into_par_iter()
        .filter(|&x| (plan.nodes[x].i as usize) < plan.n())
        .flat_map_iter(|x| {
            let (checker, records, plan) = (&checker, &records, &plan);
            plan.next[x * w..(x + 1) * w]
                .iter()
                .filter(|&&s| s != NO_NODE)
                .map(move |&s| {
                    let (a, b) = (&plan.nodes[x], &plan.nodes[s as usize]);
                    checker.edge_tube_rad(&a.q, &records[x], &b.q, &records[s as usize], 0.3)
                })
        })
        .collect();
    tubes.sort_by(f64::total_cmp);
    let n = tubes.len();
    if n == 0 {
        return Err("the plan has no edges".into());
    }
    println!(
        "{file}: {n} edges of {} kept nodes, {:.1} s",
        plan.nodes.len(),
        t.elapsed().as_secs_f64()
    );
    for p in [0.0, 0.01, 0.1, 0.5, 0.9, 1.0] {
        let v = tubes[((n - 1) as f64 * p) as usize];
        println!("  quantile {p:4}: {:.2} mrad", v * 1e3);
    }
    Ok(())
}
