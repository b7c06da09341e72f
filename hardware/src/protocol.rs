//! The wire format of the lab's ABB RAPID server (cri `abb_server.mod`), as pure functions.
//!
//! Everything is big-endian ("network order"). A request is a `u16` command code followed by
//! its `f32` parameters (one `u16` flag for `set_zone`); a reply is a `u16` ack (1 = ok,
//! 0 = error) followed by the command's payload. Lengths are known from the command code, so
//! a reader always knows how many bytes to wait for — except `get_info`, see below. Units:
//! mm, degrees, unit quaternions ordered (qw, qx, qy, qz), as RAPID's `orient` (q1..q4).
//!
//! | code | command            | request params                 | reply payload (after ack)  |
//! |------|--------------------|--------------------------------|----------------------------|
//! | 0    | `get_info`         | —                              | ASCII text, see below      |
//! | 1    | `move_joints`      | 6 × f32 (deg)                  | —                          |
//! | 2    | `move_linear`      | 7 × f32 pose                   | —                          |
//! | 3    | `move_circular`    | 14 × f32 (via pose, end pose)  | —                          |
//! | 4    | `set_tcp`          | 7 × f32 pose                   | —                          |
//! | 5    | `set_work_object`  | 7 × f32 pose                   | —                          |
//! | 6    | `set_speed`        | 2 × f32 (mm/s, deg/s)          | —                          |
//! | 7    | `set_zone`         | u16 point-motion flag, 3 × f32 | —                          |
//! | 8    | `get_joint_angles` | —                              | 6 × f32 (deg)              |
//! | 9    | `get_pose`         | —                              | 7 × f32 pose               |
//! | 99   | `close`            | —                              | no reply at all            |
//! | 100  | `emu_read_image`   | — (emulator only)              | u16 width, u16 height, w·h bytes |
//! | 101  | `emu_edge_pose`    | — (emulator only)              | 2 × f32 (x mm, yaw deg; NaN NaN = not known) |
//!
//! A pose is `x, y, z` (mm) then `qw, qx, qy, qz`. A nack is the two bytes `00 00` and
//! nothing else, whatever the command.
//!
//! **`get_info`'s length.** The RAPID server packs the ack and then the info string
//! (serial number, software version, robot type, IP — a RAPID `string`, so at most
//! [`INFO_MAX_LEN`] = 80 characters) into one message and sends no length or terminator.
//! We keep that wire format so the client works against the real controller: the client
//! reads the ack by its known length, then reads info bytes until [`INFO_MAX_LEN`] have
//! arrived, the server closes, or no byte has come for the configured idle time
//! (`info_idle_ms`, default 100 ms). The info is only shown to the user, never parsed, and
//! `get_info` is only sent at set-up, before any motion, so an early cut is harmless.
//!
//! **Emulator-only codes (100, 101).** These lie outside the RAPID server's range; the real
//! server answers any unknown code with a nack (its `DEFAULT` branch), so sending one to a
//! real arm is refused, never misread. The loopback emulator (`tactile-bench abb-emulator`)
//! answers them with the image its simulated sensor renders at the arm's pose and with the
//! true edge-relative pose, so the servo loop runs through this client unchanged.

use image::GrayImage;
use shapes::EdgePose;
use std::io::Read;
use thiserror::Error;

/// The RAPID server's default TCP port.
pub const DEFAULT_PORT: u16 = 5000;
/// Ack value for success.
pub const ACK_OK: u16 = 1;
/// Ack value for failure (a nack).
pub const ACK_ERROR: u16 = 0;
/// The longest info string the RAPID server can send (RAPID strings hold 80 characters).
pub const INFO_MAX_LEN: usize = 80;
/// The largest image side the client accepts from the emulator (guards the allocation).
pub const MAX_IMAGE_SIDE: u16 = 2048;

/// Command codes.
pub mod code {
    pub const GET_INFO: u16 = 0;
    pub const MOVE_JOINTS: u16 = 1;
    pub const MOVE_LINEAR: u16 = 2;
    pub const MOVE_CIRCULAR: u16 = 3;
    pub const SET_TCP: u16 = 4;
    pub const SET_WORK_OBJECT: u16 = 5;
    pub const SET_SPEED: u16 = 6;
    pub const SET_ZONE: u16 = 7;
    pub const GET_JOINT_ANGLES: u16 = 8;
    pub const GET_POSE: u16 = 9;
    pub const CLOSE: u16 = 99;
    /// Emulator only: the tactile image at the current pose.
    pub const EMU_READ_IMAGE: u16 = 100;
    /// Emulator only: the simulator's true edge-relative pose.
    pub const EMU_EDGE_POSE: u16 = 101;
}

/// A Cartesian pose as the RAPID server speaks it: position in mm, orientation as a unit
/// quaternion (qw, qx, qy, qz). Held in f64; it travels as f32.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPose {
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    pub qw: f64,
    pub qx: f64,
    pub qy: f64,
    pub qz: f64,
}

impl ArmPose {
    pub fn new(position_mm: [f64; 3], quaternion: [f64; 4]) -> Self {
        let [x_mm, y_mm, z_mm] = position_mm;
        let [qw, qx, qy, qz] = quaternion;
        Self {
            x_mm,
            y_mm,
            z_mm,
            qw,
            qx,
            qy,
            qz,
        }
    }

    /// The seven wire values in order.
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.x_mm, self.y_mm, self.z_mm, self.qw, self.qx, self.qy, self.qz,
        ]
    }

    pub fn from_array(v: [f64; 7]) -> Self {
        Self::new([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]])
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }

    /// The pose after the f32 round trip of the wire.
    pub fn to_wire_precision(&self) -> Self {
        Self::from_array(self.to_array().map(|v| f64::from(v as f32)))
    }
}

/// RAPID `zonedata` as `set_zone` sends it. With `point_motion` (a "fine" point) every move
/// stops exactly at its target before the server replies — what tactile servoing needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Zone {
    pub point_motion: bool,
    /// Radius of the TCP zone (mm).
    pub pzone_tcp_mm: f64,
    /// Radius of the reorientation zone (mm).
    pub pzone_ori_mm: f64,
    /// Reorientation zone (deg).
    pub zone_ori_deg: f64,
}

/// One request of the protocol.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    GetInfo,
    MoveJoints([f64; 6]),
    MoveLinear(ArmPose),
    MoveCircular {
        via: ArmPose,
        end: ArmPose,
    },
    SetTcp(ArmPose),
    SetWorkObject(ArmPose),
    SetSpeed {
        linear_mm_s: f64,
        angular_deg_s: f64,
    },
    SetZone(Zone),
    GetJointAngles,
    GetPose,
    Close,
    EmuReadImage,
    EmuEdgePose,
}

/// What a request's reply carries after the ack, which fixes how many bytes to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyShape {
    /// Nothing comes back (`close`).
    None,
    /// The ack alone.
    Ack,
    /// The ack, then ASCII info (length: see the module docs).
    Info,
    /// The ack, then 6 × f32.
    Joints,
    /// The ack, then 7 × f32.
    Pose,
    /// The ack, then u16 width, u16 height, width·height bytes.
    Image,
    /// The ack, then 2 × f32.
    EdgePose,
}

impl ReplyShape {
    /// Bytes after the ack for fixed-length payloads.
    pub fn fixed_payload_len(self) -> Option<usize> {
        match self {
            ReplyShape::None | ReplyShape::Ack => Some(0),
            ReplyShape::Joints => Some(6 * 4),
            ReplyShape::Pose => Some(7 * 4),
            ReplyShape::EdgePose => Some(2 * 4),
            ReplyShape::Info | ReplyShape::Image => None,
        }
    }
}

/// A successful reply's payload.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Ack,
    Info(String),
    Joints([f64; 6]),
    Pose(ArmPose),
    Image(GrayImage),
    /// The true edge pose; `None` (sent as two f32 NaNs, `7FC00000 7FC00000`) while the
    /// simulator does not know it (before the first press).
    EdgePose(Option<EdgePose>),
}

/// A malformed message (what the emulator reports when it decodes a request, and what the
/// client reports for a reply it cannot accept).
#[derive(Debug, Error)]
pub enum ProtocolError {
    #[error("unknown command code {0}")]
    UnknownCode(u16),
    #[error("connection closed after {got} of {expected} bytes")]
    Truncated { expected: usize, got: usize },
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error("invalid value: {0}")]
    Invalid(String),
}

impl Request {
    /// The command code.
    pub fn code(&self) -> u16 {
        match self {
            Request::GetInfo => code::GET_INFO,
            Request::MoveJoints(_) => code::MOVE_JOINTS,
            Request::MoveLinear(_) => code::MOVE_LINEAR,
            Request::MoveCircular { .. } => code::MOVE_CIRCULAR,
            Request::SetTcp(_) => code::SET_TCP,
            Request::SetWorkObject(_) => code::SET_WORK_OBJECT,
            Request::SetSpeed { .. } => code::SET_SPEED,
            Request::SetZone(_) => code::SET_ZONE,
            Request::GetJointAngles => code::GET_JOINT_ANGLES,
            Request::GetPose => code::GET_POSE,
            Request::Close => code::CLOSE,
            Request::EmuReadImage => code::EMU_READ_IMAGE,
            Request::EmuEdgePose => code::EMU_EDGE_POSE,
        }
    }

    /// The command's name as the cri client spells it (for error messages).
    pub fn name(&self) -> &'static str {
        match self {
            Request::GetInfo => "get_info",
            Request::MoveJoints(_) => "move_joints",
            Request::MoveLinear(_) => "move_linear",
            Request::MoveCircular { .. } => "move_circular",
            Request::SetTcp(_) => "set_tcp",
            Request::SetWorkObject(_) => "set_work_object",
            Request::SetSpeed { .. } => "set_speed",
            Request::SetZone(_) => "set_zone",
            Request::GetJointAngles => "get_joint_angles",
            Request::GetPose => "get_pose",
            Request::Close => "close",
            Request::EmuReadImage => "emu_read_image",
            Request::EmuEdgePose => "emu_edge_pose",
        }
    }

    /// Whether the command moves the arm (its reply comes when the motion is done, so it
    /// gets the longer move timeout).
    pub fn is_motion(&self) -> bool {
        matches!(
            self,
            Request::MoveJoints(_) | Request::MoveLinear(_) | Request::MoveCircular { .. }
        )
    }

    /// What the reply carries.
    pub fn reply_shape(&self) -> ReplyShape {
        match self {
            Request::GetInfo => ReplyShape::Info,
            Request::GetJointAngles => ReplyShape::Joints,
            Request::GetPose => ReplyShape::Pose,
            Request::Close => ReplyShape::None,
            Request::EmuReadImage => ReplyShape::Image,
            Request::EmuEdgePose => ReplyShape::EdgePose,
            _ => ReplyShape::Ack,
        }
    }

    /// The f32 parameters in wire order (after the `u16` flag for `set_zone`).
    fn float_params(&self) -> Vec<f64> {
        match self {
            Request::MoveJoints(j) => j.to_vec(),
            Request::MoveLinear(p) | Request::SetTcp(p) | Request::SetWorkObject(p) => {
                p.to_array().to_vec()
            }
            Request::MoveCircular { via, end } => {
                let mut v = via.to_array().to_vec();
                v.extend_from_slice(&end.to_array());
                v
            }
            Request::SetSpeed {
                linear_mm_s,
                angular_deg_s,
            } => vec![*linear_mm_s, *angular_deg_s],
            Request::SetZone(z) => vec![z.pzone_tcp_mm, z.pzone_ori_mm, z.zone_ori_deg],
            _ => Vec::new(),
        }
    }

    /// Whether every parameter is finite (a NaN must never reach a controller).
    pub fn params_finite(&self) -> bool {
        self.float_params().iter().all(|v| v.is_finite())
    }

    /// The request's bytes: code, then (for `set_zone`) the flag, then the f32 parameters.
    pub fn encode(&self) -> Vec<u8> {
        let params = self.float_params();
        let mut out = Vec::with_capacity(4 + 4 * params.len());
        out.extend_from_slice(&self.code().to_be_bytes());
        if let Request::SetZone(z) = self {
            out.extend_from_slice(&u16::from(z.point_motion).to_be_bytes());
        }
        for v in params {
            out.extend_from_slice(&(v as f32).to_be_bytes());
        }
        out
    }

    /// Read one request from `r` (the server side). Returns `Ok(None)` on a clean end of
    /// stream before the first byte (the client hung up between requests).
    pub fn read_from(r: &mut impl Read) -> Result<Option<Request>, ProtocolError> {
        let mut head = [0u8; 2];
        match read_full(r, &mut head)? {
            0 => return Ok(None),
            2 => {}
            got => return Err(ProtocolError::Truncated { expected: 2, got }),
        }
        let c = u16::from_be_bytes(head);
        let req = match c {
            code::GET_INFO => Request::GetInfo,
            code::MOVE_JOINTS => Request::MoveJoints(read_f32s::<6>(r)?),
            code::MOVE_LINEAR => Request::MoveLinear(ArmPose::from_array(read_f32s::<7>(r)?)),
            code::MOVE_CIRCULAR => {
                let v = read_f32s::<14>(r)?;
                let mut a = [0.0; 7];
                let mut b = [0.0; 7];
                a.copy_from_slice(&v[..7]);
                b.copy_from_slice(&v[7..]);
                Request::MoveCircular {
                    via: ArmPose::from_array(a),
                    end: ArmPose::from_array(b),
                }
            }
            code::SET_TCP => Request::SetTcp(ArmPose::from_array(read_f32s::<7>(r)?)),
            code::SET_WORK_OBJECT => {
                Request::SetWorkObject(ArmPose::from_array(read_f32s::<7>(r)?))
            }
            code::SET_SPEED => {
                let [linear_mm_s, angular_deg_s] = read_f32s::<2>(r)?;
                Request::SetSpeed {
                    linear_mm_s,
                    angular_deg_s,
                }
            }
            code::SET_ZONE => {
                let mut flag = [0u8; 2];
                read_exact_or_truncated(r, &mut flag)?;
                let [pzone_tcp_mm, pzone_ori_mm, zone_ori_deg] = read_f32s::<3>(r)?;
                Request::SetZone(Zone {
                    point_motion: u16::from_be_bytes(flag) == 1,
                    pzone_tcp_mm,
                    pzone_ori_mm,
                    zone_ori_deg,
                })
            }
            code::GET_JOINT_ANGLES => Request::GetJointAngles,
            code::GET_POSE => Request::GetPose,
            code::CLOSE => Request::Close,
            code::EMU_READ_IMAGE => Request::EmuReadImage,
            code::EMU_EDGE_POSE => Request::EmuEdgePose,
            other => return Err(ProtocolError::UnknownCode(other)),
        };
        Ok(Some(req))
    }
}

/// The two bytes of a nack.
pub fn encode_nack() -> Vec<u8> {
    ACK_ERROR.to_be_bytes().to_vec()
}

/// A successful reply's bytes: ack 1, then the payload.
pub fn encode_reply(reply: &Reply) -> Vec<u8> {
    let mut out = ACK_OK.to_be_bytes().to_vec();
    let floats = |vals: &[f64], out: &mut Vec<u8>| {
        for v in vals {
            out.extend_from_slice(&(*v as f32).to_be_bytes());
        }
    };
    match reply {
        Reply::Ack => {}
        Reply::Info(s) => {
            let ascii: Vec<u8> = s
                .bytes()
                .filter(|b| b.is_ascii() && *b != 0)
                .take(INFO_MAX_LEN)
                .collect();
            out.extend_from_slice(&ascii);
        }
        Reply::Joints(j) => floats(j, &mut out),
        Reply::Pose(p) => floats(&p.to_array(), &mut out),
        Reply::Image(img) => {
            let w = u16::try_from(img.width()).unwrap_or(u16::MAX);
            let h = u16::try_from(img.height()).unwrap_or(u16::MAX);
            out.extend_from_slice(&w.to_be_bytes());
            out.extend_from_slice(&h.to_be_bytes());
            out.extend_from_slice(img.as_raw());
        }
        Reply::EdgePose(Some(e)) => floats(&[e.x_mm, e.yaw_deg], &mut out),
        Reply::EdgePose(None) => floats(&[f64::NAN, f64::NAN], &mut out),
    }
    out
}

/// Decode big-endian f32s from `bytes` (length must be `4 * N`).
pub fn decode_f32s<const N: usize>(bytes: &[u8]) -> Option<[f64; N]> {
    if bytes.len() != 4 * N {
        return None;
    }
    let mut out = [0.0; N];
    for (o, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *o = f64::from(f32::from_be_bytes([c[0], c[1], c[2], c[3]]));
    }
    Some(out)
}

/// Read until `buf` is full or the stream ends; returns how many bytes arrived.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> Result<usize, std::io::Error> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

fn read_exact_or_truncated(r: &mut impl Read, buf: &mut [u8]) -> Result<(), ProtocolError> {
    let got = read_full(r, buf)?;
    if got < buf.len() {
        return Err(ProtocolError::Truncated {
            expected: buf.len(),
            got,
        });
    }
    Ok(())
}

fn read_f32s<const N: usize>(r: &mut impl Read) -> Result<[f64; N], ProtocolError> {
    let mut buf = vec![0u8; 4 * N];
    read_exact_or_truncated(r, &mut buf)?;
    decode_f32s::<N>(&buf).ok_or_else(|| ProtocolError::Invalid("f32 block".into()))
}
