//! A blocking TCP client for the ABB RAPID server (wire format: [`super::protocol`]).
//!
//! Every reply is read by its known length against a deadline: the read timeout is reset
//! to the time left before each `read`, so a server that trickles bytes cannot stretch the
//! wait. Motion commands reply only when the motion is done (with a "fine" zone), so they get
//! their own, longer timeout. After a timeout, a short reply or a dropped connection the
//! stream's position in the conversation is unknown (a late reply could be taken for the
//! next one), so the client marks itself broken and refuses every later command with
//! [`AbbError::Broken`]; reconnect to go on.

use super::protocol::{
    self, decode_f32s, ArmPose, Reply, ReplyShape, Request, Zone, ACK_ERROR, ACK_OK, INFO_MAX_LEN,
    MAX_IMAGE_SIDE,
};
use image::GrayImage;
use shapes::EdgePose;
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};
use thiserror::Error;

/// How long the client waits for each stage of a conversation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timeouts {
    /// TCP connect, per resolved address.
    pub connect: Duration,
    /// A whole reply to a non-motion command.
    pub read: Duration,
    /// A whole reply to a motion command (the server replies when the arm has arrived).
    pub motion: Duration,
    /// Writing one request.
    pub write: Duration,
    /// `get_info`: the text ends when no byte has come for this long (see protocol docs).
    pub info_idle: Duration,
}

impl Default for Timeouts {
    /// 2 s connect/read/write, 30 s per motion, 100 ms info idle.
    fn default() -> Self {
        Self {
            connect: Duration::from_secs(2),
            read: Duration::from_secs(2),
            motion: Duration::from_secs(30),
            write: Duration::from_secs(2),
            info_idle: Duration::from_millis(100),
        }
    }
}

/// Why a conversation with the arm failed.
#[derive(Debug, Error)]
pub enum AbbError {
    #[error("cannot resolve robot address '{addr}': {detail}")]
    Resolve { addr: String, detail: String },
    #[error("cannot connect to the robot at {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("{command}: the robot refused the command (nack)")]
    Nack { command: &'static str },
    #[error("{command}: unexpected ack value {value} (expected 0 or 1)")]
    BadAck { command: &'static str, value: u16 },
    #[error("{command}: no complete reply within {waited_ms} ms (got {got} of {expected} bytes)")]
    Timeout {
        command: &'static str,
        waited_ms: u128,
        got: usize,
        expected: usize,
    },
    #[error("{command}: short reply: the connection closed after {got} of {expected} bytes")]
    ShortReply {
        command: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("{command}: could not send the request within {waited_ms} ms")]
    WriteTimeout {
        command: &'static str,
        waited_ms: u128,
    },
    #[error("{command}: the robot closed the connection")]
    Disconnected { command: &'static str },
    #[error("{command}: {source}")]
    Io {
        command: &'static str,
        source: std::io::Error,
    },
    #[error("{command}: invalid reply: {detail}")]
    InvalidReply {
        command: &'static str,
        detail: String,
    },
    #[error("{command}: refused to send a non-finite parameter")]
    NonFinite { command: &'static str },
    #[error("the connection is out of step after an earlier error ({0}); reconnect")]
    Broken(String),
}

impl AbbError {
    /// Whether the error leaves the stream out of step with the server.
    fn breaks_stream(&self) -> bool {
        matches!(
            self,
            AbbError::Timeout { .. }
                | AbbError::WriteTimeout { .. }
                | AbbError::ShortReply { .. }
                | AbbError::Disconnected { .. }
                | AbbError::Io { .. }
                | AbbError::BadAck { .. }
                | AbbError::InvalidReply { .. }
        )
    }
}

/// A connection to one RAPID server.
#[derive(Debug)]
pub struct AbbClient {
    stream: TcpStream,
    peer: SocketAddr,
    timeouts: Timeouts,
    broken: Option<String>,
}

impl Drop for AbbClient {
    fn drop(&mut self) {
        let _ = self.goodbye();
    }
}

/// How a bounded read ended.
enum ReadEnd {
    Full,
    Eof(usize),
    TimedOut(usize),
}

impl AbbClient {
    /// Connect to `addr` (`host:port`; a bare host gets port 5000).
    pub fn connect(addr: &str, timeouts: Timeouts) -> Result<Self, AbbError> {
        let with_port = if addr.contains(':') {
            addr.to_string()
        } else {
            format!("{addr}:{}", protocol::DEFAULT_PORT)
        };
        let addrs: Vec<SocketAddr> = with_port
            .to_socket_addrs()
            .map_err(|e| AbbError::Resolve {
                addr: addr.to_string(),
                detail: e.to_string(),
            })?
            .collect();
        let mut last = None;
        for a in &addrs {
            match TcpStream::connect_timeout(a, timeouts.connect) {
                Ok(stream) => {
                    let io = |source| AbbError::Connect {
                        addr: addr.to_string(),
                        source,
                    };
                    // One request = one segment: the RAPID server reads one message per
                    // SocketReceive, so it must not be split or delayed by Nagle.
                    stream.set_nodelay(true).map_err(io)?;
                    stream.set_write_timeout(Some(timeouts.write)).map_err(io)?;
                    return Ok(Self {
                        stream,
                        peer: *a,
                        timeouts,
                        broken: None,
                    });
                }
                Err(e) => last = Some(e),
            }
        }
        Err(match last {
            Some(source) => AbbError::Connect {
                addr: addr.to_string(),
                source,
            },
            None => AbbError::Resolve {
                addr: addr.to_string(),
                detail: "no address".into(),
            },
        })
    }

    /// The server's address.
    pub fn peer(&self) -> SocketAddr {
        self.peer
    }

    /// The timeouts in force.
    pub fn timeouts(&self) -> Timeouts {
        self.timeouts
    }

    /// Whether an earlier error left the stream out of step.
    pub fn is_broken(&self) -> bool {
        self.broken.is_some()
    }

    /// The server's info text (serial number, software version, robot type, IP).
    pub fn get_info(&mut self) -> Result<String, AbbError> {
        match self.transact(&Request::GetInfo)? {
            Reply::Info(s) => Ok(s),
            _ => unreachable_reply("get_info"),
        }
    }

    /// Move to joint angles (deg, base to wrist).
    pub fn move_joints(&mut self, joints_deg: [f64; 6]) -> Result<(), AbbError> {
        self.transact(&Request::MoveJoints(joints_deg)).map(drop)
    }

    /// Linear move of the TCP to `pose` in the work object frame.
    pub fn move_linear(&mut self, pose: &ArmPose) -> Result<(), AbbError> {
        self.transact(&Request::MoveLinear(*pose)).map(drop)
    }

    /// Circular move through `via` to `end`.
    pub fn move_circular(&mut self, via: &ArmPose, end: &ArmPose) -> Result<(), AbbError> {
        self.transact(&Request::MoveCircular {
            via: *via,
            end: *end,
        })
        .map(drop)
    }

    /// Set the tool centre point (in the flange frame).
    pub fn set_tcp(&mut self, tcp: &ArmPose) -> Result<(), AbbError> {
        self.transact(&Request::SetTcp(*tcp)).map(drop)
    }

    /// Set the work object frame (in the base frame).
    pub fn set_work_object(&mut self, wobj: &ArmPose) -> Result<(), AbbError> {
        self.transact(&Request::SetWorkObject(*wobj)).map(drop)
    }

    /// Set TCP speed (mm/s) and reorientation speed (deg/s).
    pub fn set_speed(&mut self, linear_mm_s: f64, angular_deg_s: f64) -> Result<(), AbbError> {
        self.transact(&Request::SetSpeed {
            linear_mm_s,
            angular_deg_s,
        })
        .map(drop)
    }

    /// Set the motion zone.
    pub fn set_zone(&mut self, zone: &Zone) -> Result<(), AbbError> {
        self.transact(&Request::SetZone(*zone)).map(drop)
    }

    /// Current joint angles (deg).
    pub fn get_joint_angles(&mut self) -> Result<[f64; 6], AbbError> {
        match self.transact(&Request::GetJointAngles)? {
            Reply::Joints(j) => Ok(j),
            _ => unreachable_reply("get_joint_angles"),
        }
    }

    /// Current TCP pose in the work object frame.
    pub fn get_pose(&mut self) -> Result<ArmPose, AbbError> {
        match self.transact(&Request::GetPose)? {
            Reply::Pose(p) => Ok(p),
            _ => unreachable_reply("get_pose"),
        }
    }

    /// Emulator only: the tactile image rendered at the current pose.
    pub fn emu_read_image(&mut self) -> Result<GrayImage, AbbError> {
        match self.transact(&Request::EmuReadImage)? {
            Reply::Image(img) => Ok(img),
            _ => unreachable_reply("emu_read_image"),
        }
    }

    /// Emulator only: the simulator's true edge-relative pose (`None` while unknown).
    pub fn emu_edge_pose(&mut self) -> Result<Option<EdgePose>, AbbError> {
        match self.transact(&Request::EmuEdgePose)? {
            Reply::EdgePose(e) => Ok(e),
            _ => unreachable_reply("emu_edge_pose"),
        }
    }

    /// Say goodbye (the server sends no reply) and shut the socket.
    pub fn close(mut self) -> Result<(), AbbError> {
        self.goodbye()
    }

    /// Send `close` once, unless the stream is out of step (then the server would read it
    /// as part of another message), and shut the socket. Dropping the client calls this, so
    /// every run ends with `close` whichever way it ends.
    fn goodbye(&mut self) -> Result<(), AbbError> {
        let res = match &self.broken {
            Some(_) => Ok(()),
            None => self.transact(&Request::Close).map(drop),
        };
        self.broken = Some("the connection was closed".into());
        let _ = self.stream.shutdown(Shutdown::Both);
        res
    }

    /// Send one request and read its reply by its known length.
    pub fn transact(&mut self, req: &Request) -> Result<Reply, AbbError> {
        if let Some(why) = &self.broken {
            return Err(AbbError::Broken(why.clone()));
        }
        let res = self.transact_inner(req);
        if let Err(e) = &res {
            if e.breaks_stream() {
                self.broken = Some(e.to_string());
            }
        }
        res
    }

    fn transact_inner(&mut self, req: &Request) -> Result<Reply, AbbError> {
        let command = req.name();
        if !req.params_finite() {
            return Err(AbbError::NonFinite { command });
        }
        let bytes = req.encode();
        self.stream
            .write_all(&bytes)
            .and_then(|()| self.stream.flush())
            .map_err(|e| match is_timeout(&e) {
                true => AbbError::WriteTimeout {
                    command,
                    waited_ms: self.timeouts.write.as_millis(),
                },
                false => io_error(command, e),
            })?;
        let shape = req.reply_shape();
        if shape == ReplyShape::None {
            return Ok(Reply::Ack);
        }
        let limit = if req.is_motion() {
            self.timeouts.motion
        } else {
            self.timeouts.read
        };
        let deadline = Instant::now() + limit;

        let mut ack = [0u8; 2];
        self.read_reply_part(command, &mut ack, deadline, 0, 2)?;
        match u16::from_be_bytes(ack) {
            ACK_OK => {}
            ACK_ERROR => return Err(AbbError::Nack { command }),
            value => return Err(AbbError::BadAck { command, value }),
        }

        match shape {
            ReplyShape::None | ReplyShape::Ack => Ok(Reply::Ack),
            ReplyShape::Info => self.read_info(command, deadline).map(Reply::Info),
            ReplyShape::Joints => {
                let v = self.read_floats::<6>(command, deadline)?;
                Ok(Reply::Joints(v))
            }
            ReplyShape::Pose => {
                let v = self.read_floats::<7>(command, deadline)?;
                let p = ArmPose::from_array(v);
                if !p.is_finite() {
                    return Err(AbbError::InvalidReply {
                        command,
                        detail: format!("non-finite pose {v:?}"),
                    });
                }
                Ok(Reply::Pose(p))
            }
            ReplyShape::EdgePose => {
                let [x_mm, yaw_deg] = self.read_floats::<2>(command, deadline)?;
                match (x_mm.is_finite(), yaw_deg.is_finite()) {
                    (true, true) => Ok(Reply::EdgePose(Some(EdgePose::new(x_mm, yaw_deg)))),
                    _ if x_mm.is_nan() && yaw_deg.is_nan() => Ok(Reply::EdgePose(None)),
                    _ => Err(AbbError::InvalidReply {
                        command,
                        detail: format!("edge pose ({x_mm}, {yaw_deg})"),
                    }),
                }
            }
            ReplyShape::Image => {
                let mut head = [0u8; 4];
                self.read_reply_part(command, &mut head, deadline, 2, 6)?;
                let w = u16::from_be_bytes([head[0], head[1]]);
                let h = u16::from_be_bytes([head[2], head[3]]);
                if w == 0 || h == 0 || w > MAX_IMAGE_SIDE || h > MAX_IMAGE_SIDE {
                    return Err(AbbError::InvalidReply {
                        command,
                        detail: format!("image size {w}×{h} (allowed 1..={MAX_IMAGE_SIDE})"),
                    });
                }
                let n = usize::from(w) * usize::from(h);
                let mut px = vec![0u8; n];
                self.read_reply_part(command, &mut px, deadline, 6, 6 + n)?;
                GrayImage::from_raw(u32::from(w), u32::from(h), px)
                    .map(Reply::Image)
                    .ok_or_else(|| AbbError::InvalidReply {
                        command,
                        detail: "image buffer".into(),
                    })
            }
        }
    }

    fn read_floats<const N: usize>(
        &mut self,
        command: &'static str,
        deadline: Instant,
    ) -> Result<[f64; N], AbbError> {
        let mut buf = vec![0u8; 4 * N];
        self.read_reply_part(command, &mut buf, deadline, 2, 2 + 4 * N)?;
        decode_f32s::<N>(&buf).ok_or_else(|| AbbError::InvalidReply {
            command,
            detail: "f32 block".into(),
        })
    }

    /// Fill `buf` before `deadline`. `before` bytes of this reply came earlier and `total`
    /// is the whole reply's length, for the error message.
    fn read_reply_part(
        &mut self,
        command: &'static str,
        buf: &mut [u8],
        deadline: Instant,
        before: usize,
        total: usize,
    ) -> Result<(), AbbError> {
        let start = Instant::now();
        match read_until(&mut self.stream, buf, deadline).map_err(|e| io_error(command, e))? {
            ReadEnd::Full => Ok(()),
            ReadEnd::Eof(got) if before + got == 0 => Err(AbbError::Disconnected { command }),
            ReadEnd::Eof(got) => Err(AbbError::ShortReply {
                command,
                got: before + got,
                expected: total,
            }),
            ReadEnd::TimedOut(got) => Err(AbbError::Timeout {
                command,
                waited_ms: start.elapsed().as_millis(),
                got: before + got,
                expected: total,
            }),
        }
    }

    /// The info text after the ack: up to [`INFO_MAX_LEN`] bytes, ended by EOF or by
    /// `info_idle` without a byte (the RAPID server sends no length).
    fn read_info(&mut self, command: &'static str, deadline: Instant) -> Result<String, AbbError> {
        let mut out = Vec::with_capacity(INFO_MAX_LEN);
        let mut buf = [0u8; INFO_MAX_LEN];
        while out.len() < INFO_MAX_LEN {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            let wait = self.timeouts.info_idle.min(deadline - now);
            self.stream
                .set_read_timeout(Some(wait.max(Duration::from_millis(1))))
                .map_err(|e| io_error(command, e))?;
            let want = INFO_MAX_LEN - out.len();
            match self.stream.read(&mut buf[..want]) {
                Ok(0) => break,
                Ok(n) => out.extend_from_slice(&buf[..n]),
                Err(e) if is_timeout(&e) => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(io_error(command, e)),
            }
        }
        if !out.is_ascii() {
            return Err(AbbError::InvalidReply {
                command,
                detail: "info text is not ASCII".into(),
            });
        }
        Ok(String::from_utf8_lossy(&out)
            .trim_end_matches('\0')
            .to_string())
    }
}

fn unreachable_reply<T>(command: &'static str) -> Result<T, AbbError> {
    Err(AbbError::InvalidReply {
        command,
        detail: "reply of the wrong kind".into(),
    })
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}

fn io_error(command: &'static str, e: std::io::Error) -> AbbError {
    match e.kind() {
        ErrorKind::ConnectionReset
        | ErrorKind::ConnectionAborted
        | ErrorKind::BrokenPipe
        | ErrorKind::UnexpectedEof => AbbError::Disconnected { command },
        _ => AbbError::Io { command, source: e },
    }
}

/// Read into `buf` until it is full, the peer closes, or `deadline` passes.
fn read_until(
    stream: &mut TcpStream,
    buf: &mut [u8],
    deadline: Instant,
) -> Result<ReadEnd, std::io::Error> {
    let mut got = 0;
    while got < buf.len() {
        let now = Instant::now();
        if now >= deadline {
            return Ok(ReadEnd::TimedOut(got));
        }
        // A zero timeout means "block forever" to set_read_timeout: never pass one.
        stream.set_read_timeout(Some((deadline - now).max(Duration::from_millis(1))))?;
        match stream.read(&mut buf[got..]) {
            Ok(0) => return Ok(ReadEnd::Eof(got)),
            Ok(n) => got += n,
            Err(e) if is_timeout(&e) => return Ok(ReadEnd::TimedOut(got)),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(ReadEnd::Full)
}
