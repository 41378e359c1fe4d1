//! The CDR encoding of the few ROS 2 messages flexpath writes (`message_encoding = "cdr"`).
//!
//! XCDR1, little endian, as the ROS 2 writers emit it: a 4-byte encapsulation header
//! `00 01 00 00`, then the body with every primitive of size 2, 4 or 8 aligned to its size,
//! counted from the byte after the header. Strings are a `u32` length that counts the NUL, the
//! bytes and the NUL; sequences a `u32` count and the elements. Nested structures add no
//! padding of their own.

use flexpath_core::Pose;

/// A reusable CDR message buffer: [`Cdr::start`] clears it and writes the header.
#[derive(Debug, Default, Clone)]
pub struct Cdr {
    buf: Vec<u8>,
}

/// A colour, `std_msgs/ColorRGBA`.
pub type Rgba = [f32; 4];

impl Cdr {
    /// An empty buffer.
    pub fn new() -> Self {
        Self::default()
    }

    /// Clears the buffer and writes the encapsulation header (CDR little endian).
    pub fn start(&mut self) -> &mut Self {
        self.buf.clear();
        self.buf.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        self
    }

    /// The encoded message.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }

    fn align(&mut self, n: usize) {
        let body = self.buf.len() - 4;
        let pad = (n - body % n) % n;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }

    /// `bool` (one byte).
    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.buf.push(u8::from(v));
        self
    }

    /// `int32`.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// `uint32` (also a sequence's length).
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A sequence's element count.
    pub fn count(&mut self, n: usize) -> &mut Self {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX))
    }

    /// `float32`.
    pub fn f32(&mut self, v: f32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// `float64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// `string`.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.count(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// `string[]`.
    pub fn strings<S: AsRef<str>>(&mut self, v: &[S]) -> &mut Self {
        self.count(v.len());
        for s in v {
            self.string(s.as_ref());
        }
        self
    }

    /// `float64[]`.
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        self.count(v.len());
        for &x in v {
            self.f64(x);
        }
        self
    }

    /// `uint8[]`.
    pub fn bytes_seq(&mut self, v: &[u8]) -> &mut Self {
        self.count(v.len());
        self.buf.extend_from_slice(v);
        self
    }

    /// `builtin_interfaces/Time` (or `Duration`) of a time in nanoseconds (>= 0).
    pub fn time(&mut self, t_ns: u64) -> &mut Self {
        let sec = i32::try_from(t_ns / 1_000_000_000).unwrap_or(i32::MAX);
        self.i32(sec).u32((t_ns % 1_000_000_000) as u32)
    }

    /// `std_msgs/Header`.
    pub fn header(&mut self, t_ns: u64, frame_id: &str) -> &mut Self {
        self.time(t_ns).string(frame_id)
    }

    /// `geometry_msgs/Point` or `Vector3`.
    pub fn xyz(&mut self, v: [f64; 3]) -> &mut Self {
        self.f64(v[0]).f64(v[1]).f64(v[2])
    }

    /// `geometry_msgs/Pose` (or, the same bytes, `Transform`).
    pub fn pose(&mut self, p: &Pose) -> &mut Self {
        let t = p.translation.vector;
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(&p.rotation);
        self.xyz([t.x, t.y, t.z])
            .f64(q.i)
            .f64(q.j)
            .f64(q.k)
            .f64(q.w)
    }

    /// `std_msgs/ColorRGBA`.
    pub fn rgba(&mut self, c: Rgba) -> &mut Self {
        for v in c {
            self.f32(v);
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hex(b: &[u8]) -> String {
        b.iter().map(|x| format!("{x:02x}")).collect()
    }

    /// The golden vector of MCAP.md section 2.3, which mcap-ros2-support, rosbags and another
    /// writer produced byte for byte: a JointState with two names and two positions.
    #[test]
    fn joint_state_reference_bytes() {
        let mut c = Cdr::new();
        c.start()
            .header(1_000_000_500, "base")
            .strings(&["j1", "j2"])
            .f64s(&[0.1, -0.2])
            .f64s(&[])
            .f64s(&[]);
        assert_eq!(c.bytes().len(), 76);
        assert_eq!(
            hex(c.bytes()),
            "0001000001000000f401000005000000626173650000000002000000030000006a310000\
             030000006a32000002000000000000009a9999999999b93f9a9999999999c9bf00000000\
             00000000"
        );
    }

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut c = Cdr::new();
        c.start().bool(true).f64(1.0);
        // 1 byte, 7 of padding, 8 of float64, after the 4 of the header.
        assert_eq!(c.bytes().len(), 4 + 16);
        // bool at 0, 3 of padding, float32 at 4..8, bool at 8, 3 of padding, int32 at 12..16.
        c.start().bool(true).f32(1.0).bool(false).i32(2);
        assert_eq!(c.bytes().len(), 4 + 16);
    }
}
