//! The `ros2msg` schema texts of the messages flexpath writes, written out here from the
//! message definitions of ros2/common_interfaces (rolling; Humble and Jazzy have the same
//! fields): the top-level definition, then each type it uses after a line of 80 `=` and a
//! `MSG: pkg/Type` line (rosbag2's `docs/message_definition_encoding.md`).
//!
//! The texts are checked against the real ROS 2 types by the Python tests: rosbags parses the
//! schema records of a written file and their RIHS01 hashes must equal the Jazzy types'.

/// One message definition: its short name (`pkg/Type`) and its fields, one per line.
#[derive(Debug, Clone, Copy)]
struct Def {
    name: &'static str,
    fields: &'static str,
}

const TIME: Def = Def {
    name: "builtin_interfaces/Time",
    fields: "int32 sec\nuint32 nanosec",
};
const DURATION: Def = Def {
    name: "builtin_interfaces/Duration",
    fields: "int32 sec\nuint32 nanosec",
};
const HEADER: Def = Def {
    name: "std_msgs/Header",
    fields: "builtin_interfaces/Time stamp\nstring frame_id",
};
const POINT: Def = Def {
    name: "geometry_msgs/Point",
    fields: "float64 x\nfloat64 y\nfloat64 z",
};
const VECTOR3: Def = Def {
    name: "geometry_msgs/Vector3",
    fields: "float64 x\nfloat64 y\nfloat64 z",
};
const QUATERNION: Def = Def {
    name: "geometry_msgs/Quaternion",
    fields: "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
};
const POSE: Def = Def {
    name: "geometry_msgs/Pose",
    fields: "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
};
const POSE_STAMPED: Def = Def {
    name: "geometry_msgs/PoseStamped",
    fields: "std_msgs/Header header\ngeometry_msgs/Pose pose",
};
const TRANSFORM: Def = Def {
    name: "geometry_msgs/Transform",
    fields: "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
};
const TRANSFORM_STAMPED: Def = Def {
    name: "geometry_msgs/TransformStamped",
    fields: "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform",
};
const WRENCH: Def = Def {
    name: "geometry_msgs/Wrench",
    fields: "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque",
};
const COLOR: Def = Def {
    name: "std_msgs/ColorRGBA",
    fields: "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
};
const COMPRESSED_IMAGE: Def = Def {
    name: "sensor_msgs/CompressedImage",
    fields: "std_msgs/Header header\nstring format\nuint8[] data",
};
const UV: Def = Def {
    name: "visualization_msgs/UVCoordinate",
    fields: "float32 u\nfloat32 v",
};
const MESH_FILE: Def = Def {
    name: "visualization_msgs/MeshFile",
    fields: "string filename\nuint8[] data",
};
const MARKER: Def = Def {
    name: "visualization_msgs/Marker",
    fields: "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
             int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
             int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
             int32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
             std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
             geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
             builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
             std_msgs/ColorRGBA[] colors\nstring texture_resource\n\
             sensor_msgs/CompressedImage texture\n\
             visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n\
             visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials",
};
const JOINT_TRAJECTORY_POINT: Def = Def {
    name: "trajectory_msgs/JointTrajectoryPoint",
    fields: "float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\n\
             float64[] effort\nbuiltin_interfaces/Duration time_from_start",
};

/// A ROS 2 message type: its full name (`pkg/msg/Type`, what rosbag2 uses as the topic type),
/// its fields and every type it uses.
#[derive(Debug, Clone, Copy)]
pub struct Schema {
    /// `pkg/msg/Type`.
    pub name: &'static str,
    fields: &'static str,
    deps: &'static [Def],
}

impl Schema {
    /// The `ros2msg` text (MCAP schema data).
    pub fn text(&self) -> String {
        let mut out = String::from(self.fields);
        out.push('\n');
        for d in self.deps {
            out.push_str(&"=".repeat(80));
            out.push_str("\nMSG: ");
            out.push_str(d.name);
            out.push('\n');
            out.push_str(d.fields);
            out.push('\n');
        }
        out
    }
}

/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: Schema = Schema {
    name: "sensor_msgs/msg/JointState",
    fields: "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
             float64[] effort",
    deps: &[HEADER, TIME],
};

/// `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE: Schema = Schema {
    name: "tf2_msgs/msg/TFMessage",
    fields: "geometry_msgs/TransformStamped[] transforms",
    deps: &[
        TRANSFORM_STAMPED,
        HEADER,
        TIME,
        TRANSFORM,
        VECTOR3,
        QUATERNION,
    ],
};

/// `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED_MSG: Schema = Schema {
    name: "geometry_msgs/msg/PoseStamped",
    fields: POSE_STAMPED.fields,
    deps: &[HEADER, TIME, POSE, POINT, QUATERNION],
};

/// `nav_msgs/msg/Path`.
pub const PATH: Schema = Schema {
    name: "nav_msgs/msg/Path",
    fields: "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses",
    deps: &[HEADER, TIME, POSE_STAMPED, POSE, POINT, QUATERNION],
};

/// `std_msgs/msg/Float64`.
pub const FLOAT64: Schema = Schema {
    name: "std_msgs/msg/Float64",
    fields: "float64 data",
    deps: &[],
};

/// `std_msgs/msg/String`.
pub const STRING: Schema = Schema {
    name: "std_msgs/msg/String",
    fields: "string data",
    deps: &[],
};

/// `geometry_msgs/msg/WrenchStamped`.
pub const WRENCH_STAMPED: Schema = Schema {
    name: "geometry_msgs/msg/WrenchStamped",
    fields: "std_msgs/Header header\ngeometry_msgs/Wrench wrench",
    deps: &[HEADER, TIME, WRENCH, VECTOR3],
};

/// `visualization_msgs/msg/MarkerArray`.
pub const MARKER_ARRAY: Schema = Schema {
    name: "visualization_msgs/msg/MarkerArray",
    fields: "visualization_msgs/Marker[] markers",
    deps: &[
        MARKER,
        HEADER,
        TIME,
        POSE,
        POINT,
        QUATERNION,
        VECTOR3,
        COLOR,
        DURATION,
        COMPRESSED_IMAGE,
        UV,
        MESH_FILE,
    ],
};

/// `trajectory_msgs/msg/JointTrajectory`.
pub const JOINT_TRAJECTORY: Schema = Schema {
    name: "trajectory_msgs/msg/JointTrajectory",
    fields: "std_msgs/Header header\nstring[] joint_names\n\
             trajectory_msgs/JointTrajectoryPoint[] points",
    deps: &[HEADER, TIME, JOINT_TRAJECTORY_POINT, DURATION],
};

/// Every schema flexpath writes.
pub const ALL: [Schema; 9] = [
    JOINT_STATE,
    TF_MESSAGE,
    POSE_STAMPED_MSG,
    PATH,
    FLOAT64,
    STRING,
    WRENCH_STAMPED,
    MARKER_ARRAY,
    JOINT_TRAJECTORY,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_type_a_definition_uses_is_defined_once() {
        for s in ALL {
            let text = s.text();
            let mut defined: Vec<&str> = s.deps.iter().map(|d| d.name).collect();
            let n = defined.len();
            defined.sort_unstable();
            defined.dedup();
            assert_eq!(defined.len(), n, "{}: a section twice", s.name);
            for line in text.lines() {
                let Some(ty) = line.split_whitespace().next() else {
                    continue;
                };
                let ty = ty.trim_end_matches("[]");
                if ty.contains('/') && !line.starts_with("MSG:") {
                    assert!(
                        defined.contains(&ty),
                        "{}: {ty} is used, not defined",
                        s.name
                    );
                }
            }
        }
    }
}
