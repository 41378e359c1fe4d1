//! The `flexpath` binary: a thin layer over the flexpath library crates.

mod args;
mod batch;
mod demo;
mod keys;
mod live_log;
mod mcap_export;
mod patient;
mod planning;
mod robot_run;
mod simulate;
mod urdf_import;
mod view;

use std::fs::File;
use std::io::{self, BufRead, BufReader, Write};
use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use flexpath_core::ik::ArmIk;
use flexpath_core::RobotModel;

use crate::args::{BatchInput, Cli, Command, SpecFormat};
use flexpath_cli::protocol as kin;

/// Reads a text file; also says whether its name ends in `.json` (the other format otherwise).
pub(crate) fn read_text_file(path: &Path, what: &str) -> Result<(String, bool)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read {what} {}", path.display()))?;
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    Ok((text, is_json))
}

/// Writes `value` as pretty JSON (with a final newline) to `dir/summary.json`.
pub(crate) fn write_summary(dir: &Path, value: &impl serde::Serialize) -> Result<()> {
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(value)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

pub(crate) fn load_robot(name: &str) -> Result<RobotModel> {
    Ok(RobotModel::load(name)?)
}

fn open_input(batch: &BatchInput) -> Result<Box<dyn BufRead>> {
    match &batch.input {
        Some(p) if p.as_os_str() != "-" => {
            let f = File::open(p).with_context(|| format!("cannot open {}", p.display()))?;
            Ok(Box::new(BufReader::new(f)))
        }
        _ => Ok(Box::new(io::stdin().lock())),
    }
}

/// Exit codes: 0 all good, 1 some request failed, 2 usage or setup error.
fn run(cli: Cli) -> Result<ExitCode> {
    let stdout = io::stdout();
    let mut out = io::BufWriter::new(stdout.lock());
    let mut err = io::stderr();
    let stats = match cli.command {
        Command::Fk(a) => {
            let model = load_robot(&a.robot.robot)?;
            let ik = ArmIk::new(&model).ok();
            let handle = |r| kin::fk(&model, ik.as_ref(), r);
            match a.q {
                Some(q) => {
                    let q: [f64; 7] = q.try_into().map_err(|v: Vec<f64>| {
                        anyhow::anyhow!("--q needs 7 comma-separated numbers, got {}", v.len())
                    })?;
                    single(
                        "fk",
                        kin::FkRequest {
                            q,
                            frames: a.frames,
                        },
                        handle,
                        &mut out,
                    )?
                }
                None => batch::run("fk", open_input(&a.batch)?, &mut out, &mut err, handle)?,
            }
        }
        Command::Ik(a) => {
            let model = load_robot(&a.robot.robot)?;
            let solver = ArmIk::new(&model).with_context(|| format!("robot `{}`", model.name()))?;
            let handle = |r| kin::ik(&solver, r);
            match (a.pose, a.param.or(a.q7)) {
                (Some(p), Some(_)) => {
                    let pose: [f64; 16] = p.try_into().map_err(|v: Vec<f64>| {
                        anyhow::anyhow!(
                            "--pose needs 16 comma-separated numbers (row-major 4x4), got {}",
                            v.len()
                        )
                    })?;
                    let req = kin::IkRequest {
                        pose,
                        param: a.param,
                        q7: a.q7,
                        q1_ref: a.q1_ref,
                    };
                    single("ik", req, handle, &mut out)?
                }
                _ => batch::run("ik", open_input(&a.batch)?, &mut out, &mut err, handle)?,
            }
        }
        Command::Plan(a) => {
            let model = load_robot(&a.robot.robot)?;
            planning::run_plan(&a, &model)?;
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Map(a) => {
            let model = load_robot(&a.robot.robot)?;
            planning::run_map(&a, &model)?;
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::View(a) => {
            let (path, bytes) = view::run_view(&a)?;
            println!(
                "wrote {} ({:.1} MiB; open it in a browser, no server needed)",
                path.display(),
                bytes as f64 / 1048576.0
            );
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Mcap(a) => {
            let stats = mcap_export::run_mcap(&a)?;
            println!("{}", mcap_export::describe(&stats));
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Simulate(a) => {
            let model = a.robot.as_deref().map(load_robot).transpose()?;
            let (s, soak) = simulate::run_simulate(&a, model.as_ref())?;
            simulate::print_summary(&s, &a.out, !a.no_plots);
            if let Some(soak) = &soak {
                println!("  {}", soak.describe());
            }
            // A stop asked for with --stop-at that came to rest along the path is a success.
            let stopped_as_asked = a.stop_at.is_some() && s.stop.mode == "path";
            let ok = (s.finished || stopped_as_asked)
                && s.cycles_over_limit == 0
                && s.fault.is_none()
                && soak.as_ref().is_none_or(|k| k.ok(stopped_as_asked));
            batch::BatchStats {
                ok: usize::from(ok),
                failed: usize::from(!ok),
            }
        }
        Command::Run(a) => {
            let ok = robot_run::run_robot(&a)?;
            batch::BatchStats {
                ok: usize::from(ok),
                failed: usize::from(!ok),
            }
        }
        Command::SendOffsets(a) => {
            robot_run::send_offsets(&a)?;
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Keygen(a) => {
            keys::keygen(&a)?;
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Demo(a) => {
            demo::run_demo(&a)?;
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Baseline(a) => {
            // Without --robot: the plan's robot, or the Panda.
            let model = a.robot.as_deref().map(load_robot).transpose()?;
            // Stopping is the baseline's expected outcome, not a failure of the command.
            simulate::run_baseline(&a, model)?;
            batch::BatchStats { ok: 1, failed: 0 }
        }
        Command::Verify(a) => {
            let ok = planning::run_verify(&a)?;
            batch::BatchStats {
                ok: usize::from(ok),
                failed: usize::from(!ok),
            }
        }
        Command::Robot(a) => {
            let spec = match &a.from_urdf {
                Some(file) => {
                    let label = file.display().to_string();
                    let text = std::fs::read_to_string(file)
                        .with_context(|| format!("cannot read {label}"))?;
                    let imported = urdf_import::import(
                        &text,
                        &label,
                        &urdf_import::ImportOptions {
                            base: a.base.clone(),
                            tip: a.tip.clone(),
                            name: a.name.clone(),
                            qdd_max_rad_s2: a.qdd_max.clone(),
                            qddd_max_rad_s3: a.qddd_max.clone(),
                            snap_rad: a.snap_angles,
                        },
                    )?;
                    for line in &imported.report {
                        eprintln!("flexpath robot: {line}");
                    }
                    imported.spec
                }
                None => load_robot(&a.robot.robot)?.spec().clone(),
            };
            let text = match a.format {
                SpecFormat::Toml => flexpath_core::robot::spec_to_toml(&spec)?,
                SpecFormat::Json => serde_json::to_string_pretty(&spec)? + "\n",
            };
            match &a.out {
                Some(path) => {
                    std::fs::write(path, &text)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    eprintln!("flexpath robot: wrote {}", path.display());
                }
                None => {
                    out.write_all(text.as_bytes())?;
                    out.flush()?;
                }
            }
            batch::BatchStats { ok: 1, failed: 0 }
        }
    };
    Ok(if stats.failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// One request given by flags: the result on stdout, an error on stderr.
fn single<Req, Resp: serde::Serialize>(
    command: &str,
    req: Req,
    handle: impl FnOnce(Req) -> Result<Resp, String>,
    out: &mut impl Write,
) -> Result<batch::BatchStats> {
    match handle(req) {
        Ok(resp) => {
            serde_json::to_writer(&mut *out, &resp)?;
            out.write_all(b"\n")?;
            out.flush()?;
            Ok(batch::BatchStats { ok: 1, failed: 0 })
        }
        Err(message) => {
            eprintln!("flexpath {command}: {message}");
            Ok(batch::BatchStats { ok: 0, failed: 1 })
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            // A closed pipe (e.g. `| head`) is not an error worth reporting.
            if e.chain().any(|c| {
                c.downcast_ref::<io::Error>()
                    .is_some_and(|io| io.kind() == io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("flexpath: error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(2)
        }
    }
}
