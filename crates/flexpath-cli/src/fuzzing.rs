//! Every parser of outside input, by name, as the fuzz targets (`fuzz/fuzz_targets/`) and the
//! corpus replay test (`tests/fuzz_corpus.rs`) call it: the bytes go in, an error or a value
//! comes out, and nothing may panic, hang or allocate without bound.

use std::sync::LazyLock;

use flexpath_core::ik::ArmIk;
use flexpath_core::RobotModel;

/// The targets, by name (also the names of the directories in `fuzz/corpus/`).
pub const TARGETS: &[&str] = &[
    "plan_file",
    "path_csv",
    "path_json",
    "robot_toml",
    "robot_json",
    "offsets_csv",
    "scene",
    "mesh_file",
    "udp_datagram",
    "fk_request",
    "ik_request",
];

static PANDA: LazyLock<(RobotModel, Option<ArmIk>)> = LazyLock::new(|| {
    let m = RobotModel::panda();
    let ik = ArmIk::new(&m).ok();
    (m, ik)
});

static IIWA: LazyLock<Option<ArmIk>> = LazyLock::new(|| ArmIk::new(&RobotModel::iiwa14()).ok());

/// The bytes with the last four replaced by the CRC-32 of the others (a plan file's checksum
/// made to match, so that mutations reach the parser behind it).
fn with_crc(data: &[u8]) -> Vec<u8> {
    let mut b = data.to_vec();
    if b.len() >= 4 {
        let n = b.len() - 4;
        let crc = crc32fast::hash(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
    }
    b
}

/// Runs the parser `target` on `data`; whether it accepted the input. Unknown targets are
/// refused with `false`.
pub fn run(target: &str, data: &[u8]) -> bool {
    let text = std::str::from_utf8(data).ok();
    match target {
        "plan_file" => {
            let plain = flexpath_core::plan::Plan::from_bytes(data).is_ok();
            let fixed = flexpath_core::plan::Plan::from_bytes(&with_crc(data));
            if let Ok(p) = &fixed {
                // A file that parses is structurally sound: the verifier and the executor
                // must take it without panicking (they may refuse it). The verifier only for
                // small plans without a scene: certifying a scene plan's edges takes about a
                // second per hundred nodes (ten under the fuzzer's sanitizer), which is its
                // cost, not a hang (the first timeout the fuzzer reported).
                if p.nodes.len() < 2_000 && p.collision.is_none() {
                    let _ = flexpath_core::verify::verify(p);
                }
                let _ = flexpath_rt::executor::Executor::new(p);
            }
            // The same bytes read through a window (`simulate` and `run` do): refused or
            // opened, never a panic; opened, the executor takes it.
            let file = std::env::temp_dir().join(format!(
                "flexpath-fuzz-plan-{}-{:?}.fxp",
                std::process::id(),
                std::thread::current().id()
            ));
            if std::fs::write(&file, with_crc(data)).is_ok() {
                if let Ok(s) = flexpath_core::plan::StreamedPlan::open(&file) {
                    let _ = flexpath_rt::executor::Executor::new(&s);
                }
                let _ = std::fs::remove_file(&file);
            }
            plain || fixed.is_ok()
        }
        "path_csv" => text.is_some_and(|t| flexpath_core::path::Path::from_csv_str(t).is_ok()),
        "path_json" => text.is_some_and(|t| flexpath_core::path::Path::from_json_str(t).is_ok()),
        "robot_toml" => text.is_some_and(|t| {
            RobotModel::from_toml_str(t).is_ok_and(|m| {
                // A robot that loads must survive its kinematics and IK.
                let _ = ArmIk::new(&m).map(|ik| {
                    let q = [0.1; 7];
                    flexpath_core::ik::RedundantIk::param_of(&ik, &q)
                });
                let _ = flexpath_core::kinematics::jacobian(&m, &[0.1; 7]);
                true
            })
        }),
        "robot_json" => text.is_some_and(|t| RobotModel::from_json_str(t).is_ok()),
        "offsets_csv" => text.is_some_and(|t| flexpath_rt::setup::parse_offsets_csv(t).is_ok()),
        "scene" => text.is_some_and(|t| {
            flexpath_core::collision::scene::Scene::parse(t, "fuzz input").is_ok()
        }),
        // A scene's mesh file, read as STL and as OBJ; a mesh that cleans must take a
        // distance query and an inside test.
        "mesh_file" => ["f.stl", "f.obj"].iter().any(|name| {
            use flexpath_core::collision::mesh;
            mesh::read_mesh(data, name).is_ok_and(|raw| {
                if let Ok(c) = mesh::clean(&raw.vertices, &raw.triangles) {
                    let m = mesh::MeshShape::new(&c);
                    let (a, b) = (
                        flexpath_core::nalgebra::Vector3::new(0.1, 0.2, 0.3),
                        flexpath_core::nalgebra::Vector3::new(-0.2, 0.1, 0.5),
                    );
                    let _ = m.surface_distance(&a, &b, 0.05);
                    let _ = m.contains(&a);
                }
                true
            })
        }),
        // Offset and force datagrams: the same bytes through both parsers, and through a
        // key's tag check (then the parsers of what it lets through).
        "udp_datagram" => {
            use flexpath_rt::udp::{Datagram, ForceDatagram, Key};
            let offset = Datagram::decode(data).is_ok();
            let force = ForceDatagram::decode(data).is_ok();
            let sealed = Key::from_bytes(&[0x5a; 32]).open(data).is_ok_and(|body| {
                Datagram::decode(body).is_ok() || ForceDatagram::decode(body).is_ok()
            });
            offset || force || sealed
        }
        "fk_request" => text.is_some_and(|t| {
            let (m, ik) = &*PANDA;
            crate::protocol::fk_line(m, ik.as_ref(), t).is_ok()
        }),
        "ik_request" => text.is_some_and(|t| {
            let franka = PANDA
                .1
                .as_ref()
                .is_some_and(|ik| crate::protocol::ik_line(ik, t).is_ok());
            let srs = IIWA
                .as_ref()
                .is_some_and(|ik| crate::protocol::ik_line(ik, t).is_ok());
            franka || srs
        }),
        _ => false,
    }
}
