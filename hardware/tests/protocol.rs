//! Golden byte sequences of the ABB RAPID-server protocol: every request the client can
//! send and every reply it can read, written out by hand from the wire format (big-endian
//! u16 code, f32 parameters; u16 ack then payload), so a change of the encoding fails here.
//! f32 constants used: 0.0 = 00000000, 0.5 = 3F000000, 1.0 = 3F800000, −1.0 = BF800000,
//! 2.0 = 40000000, 10.0 = 41200000, 100.0 = 42C80000, −2.5 = C0200000, 90.0 = 42B40000.

use hardware::protocol::{encode_nack, encode_reply, ArmPose, Reply, Request, Zone};
use hardware::{AbbClient, AbbError, Timeouts};
use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::mpsc;
use std::thread;
use std::time::Duration;

fn hex(s: &str) -> Vec<u8> {
    let s: String = s.chars().filter(|c| !c.is_whitespace()).collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn pose_a() -> ArmPose {
    // x 100, y −2.5, z 10, q = (0.5, 0.5, −1, 2) (not unit: the wire does not care).
    ArmPose::new([100.0, -2.5, 10.0], [0.5, 0.5, -1.0, 2.0])
}
const POSE_A: &str = "42C80000 C0200000 41200000 3F000000 3F000000 BF800000 40000000";

fn pose_b() -> ArmPose {
    ArmPose::new([0.0, 1.0, 2.0], [1.0, 0.0, 0.0, 0.0])
}
const POSE_B: &str = "00000000 3F800000 40000000 3F800000 00000000 00000000 00000000";

/// (request, its golden bytes).
fn golden_requests() -> Vec<(Request, Vec<u8>)> {
    vec![
        (Request::GetInfo, hex("0000")),
        (
            Request::MoveJoints([0.0, 90.0, -1.0, 0.5, 10.0, 100.0]),
            hex("0001 00000000 42B40000 BF800000 3F000000 41200000 42C80000"),
        ),
        (
            Request::MoveLinear(pose_a()),
            hex(&format!("0002 {POSE_A}")),
        ),
        (
            Request::MoveCircular {
                via: pose_a(),
                end: pose_b(),
            },
            hex(&format!("0003 {POSE_A} {POSE_B}")),
        ),
        (Request::SetTcp(pose_b()), hex(&format!("0004 {POSE_B}"))),
        (
            Request::SetWorkObject(pose_a()),
            hex(&format!("0005 {POSE_A}")),
        ),
        (
            Request::SetSpeed {
                linear_mm_s: 100.0,
                angular_deg_s: 10.0,
            },
            hex("0006 42C80000 41200000"),
        ),
        (
            Request::SetZone(Zone {
                point_motion: true,
                pzone_tcp_mm: 0.0,
                pzone_ori_mm: 0.0,
                zone_ori_deg: 0.0,
            }),
            hex("0007 0001 00000000 00000000 00000000"),
        ),
        (
            Request::SetZone(Zone {
                point_motion: false,
                pzone_tcp_mm: 10.0,
                pzone_ori_mm: 2.0,
                zone_ori_deg: 0.5,
            }),
            hex("0007 0000 41200000 40000000 3F000000"),
        ),
        (Request::GetJointAngles, hex("0008")),
        (Request::GetPose, hex("0009")),
        (Request::Close, hex("0063")),
        (Request::EmuReadImage, hex("0064")),
        (Request::EmuEdgePose, hex("0065")),
    ]
}

#[test]
fn every_request_encodes_to_its_golden_bytes_and_decodes_back() {
    for (req, bytes) in golden_requests() {
        assert_eq!(req.encode(), bytes, "{}", req.name());
        let back = Request::read_from(&mut bytes.as_slice()).unwrap().unwrap();
        assert_eq!(back, req, "{}", req.name());
    }
}

#[test]
fn f32_rounding_is_what_goes_on_the_wire() {
    // 0.1 is not an f32: it travels as 3DCCCCCD.
    let req = Request::SetSpeed {
        linear_mm_s: 0.1,
        angular_deg_s: 1.0,
    };
    assert_eq!(req.encode(), hex("0006 3DCCCCCD 3F800000"));
}

#[test]
fn truncated_and_unknown_requests_are_errors() {
    let bytes = hex("0002 42C80000 C020");
    assert!(Request::read_from(&mut bytes.as_slice()).is_err());
    let bytes = hex("0042");
    assert!(Request::read_from(&mut bytes.as_slice()).is_err());
    assert!(Request::read_from(&mut [].as_slice()).unwrap().is_none());
}

/// (reply payload, golden bytes).
fn golden_replies() -> Vec<(Reply, Vec<u8>)> {
    let img = image::GrayImage::from_raw(3, 2, vec![0, 255, 0, 255, 0, 7]).unwrap();
    vec![
        (Reply::Ack, hex("0001")),
        (
            Reply::Info("IRB 120, 6.08".into()),
            [hex("0001"), b"IRB 120, 6.08".to_vec()].concat(),
        ),
        (
            Reply::Joints([0.0, 90.0, -1.0, 0.5, 10.0, 100.0]),
            hex("0001 00000000 42B40000 BF800000 3F000000 41200000 42C80000"),
        ),
        (Reply::Pose(pose_a()), hex(&format!("0001 {POSE_A}"))),
        (Reply::Image(img), hex("0001 0003 0002 00FF00 FF0007")),
        (
            Reply::EdgePose(Some(shapes::EdgePose::new(-2.5, 90.0))),
            hex("0001 C0200000 42B40000"),
        ),
        (Reply::EdgePose(None), hex("0001 7FC00000 7FC00000")),
    ]
}

#[test]
fn every_reply_encodes_to_its_golden_bytes() {
    for (reply, bytes) in golden_replies() {
        assert_eq!(encode_reply(&reply), bytes, "{reply:?}");
    }
    assert_eq!(encode_nack(), hex("0000"));
}

fn fast() -> Timeouts {
    Timeouts {
        connect: Duration::from_millis(500),
        read: Duration::from_millis(200),
        motion: Duration::from_millis(200),
        write: Duration::from_millis(200),
        info_idle: Duration::from_millis(50),
    }
}

/// A one-shot server on 127.0.0.1:0: reads `expect.len()` bytes, sends them back over the
/// channel, writes `reply`, then holds the socket open for `hold` before closing.
fn scripted_server(
    expect: usize,
    reply: Vec<u8>,
    hold: Duration,
) -> (String, mpsc::Receiver<Vec<u8>>, thread::JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let (tx, rx) = mpsc::channel();
    let h = thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let mut got = vec![0u8; expect];
        let _ = s.read_exact(&mut got);
        let _ = tx.send(got);
        let _ = s.write_all(&reply);
        thread::sleep(hold);
    });
    (addr, rx, h)
}

#[test]
fn client_sends_the_golden_bytes_and_parses_the_golden_replies() -> Result<(), AbbError> {
    let pose_reply = hex(&format!("0001 {POSE_A}"));
    let (addr, rx, h) = scripted_server(2, pose_reply, Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast())?;
    let p = c.get_pose()?;
    assert_eq!(rx.recv().unwrap(), hex("0009"));
    assert_eq!(p, pose_a());
    h.join().unwrap();

    let joints = hex("0001 00000000 42B40000 BF800000 3F000000 41200000 42C80000");
    let (addr, rx, h) = scripted_server(2, joints, Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast())?;
    assert_eq!(c.get_joint_angles()?, [0.0, 90.0, -1.0, 0.5, 10.0, 100.0]);
    assert_eq!(rx.recv().unwrap(), hex("0008"));
    h.join().unwrap();

    let (addr, rx, h) = scripted_server(30, hex("0001"), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast())?;
    c.move_linear(&pose_a())?;
    assert_eq!(rx.recv().unwrap(), hex(&format!("0002 {POSE_A}")));
    h.join().unwrap();

    // Info: ack then ASCII with no length; the server keeps the socket open, so the
    // text ends by the idle time.
    let info = [
        hex("0001"),
        b"1200-500001, 6.08.1, IRB 120, 127.0.0.1".to_vec(),
    ]
    .concat();
    let (addr, rx, h) = scripted_server(2, info, Duration::from_millis(300));
    let mut c = AbbClient::connect(&addr, fast())?;
    assert_eq!(c.get_info()?, "1200-500001, 6.08.1, IRB 120, 127.0.0.1");
    assert_eq!(rx.recv().unwrap(), hex("0000"));
    h.join().unwrap();

    let img = hex("0001 0003 0002 00FF00 FF0007");
    let (addr, _rx, h) = scripted_server(2, hex("0001 7FC00000 7FC00000"), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast())?;
    assert_eq!(c.emu_edge_pose()?, None);
    h.join().unwrap();
    let (addr, _rx, h) = scripted_server(2, hex("0001 C0200000 42B40000"), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast())?;
    assert_eq!(c.emu_edge_pose()?, Some(shapes::EdgePose::new(-2.5, 90.0)));
    h.join().unwrap();

    let (addr, _rx, h) = scripted_server(2, img, Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast())?;
    let im = c.emu_read_image()?;
    assert_eq!((im.width(), im.height()), (3, 2));
    assert_eq!(im.as_raw(), &vec![0, 255, 0, 255, 0, 7]);
    h.join().unwrap();

    // close: the two bytes 0063 and no reply awaited.
    let (addr, rx, h) = scripted_server(2, Vec::new(), Duration::ZERO);
    let c = AbbClient::connect(&addr, fast())?;
    c.close()?;
    assert_eq!(rx.recv().unwrap(), hex("0063"));
    h.join().unwrap();
    Ok(())
}

#[test]
fn nack_is_a_typed_error_and_keeps_the_stream_usable() -> Result<(), AbbError> {
    // nack for the first request, then a good ack for the second.
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let h = thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut buf = [0u8; 10];
        s.read_exact(&mut buf).unwrap(); // set_speed
        s.write_all(&hex("0000")).unwrap();
        s.read_exact(&mut buf).unwrap(); // set_speed again
        s.write_all(&hex("0001")).unwrap();
    });
    let mut c = AbbClient::connect(&addr, fast())?;
    let e = c.set_speed(10.0, 2.0).unwrap_err();
    assert!(
        matches!(
            e,
            AbbError::Nack {
                command: "set_speed"
            }
        ),
        "{e}"
    );
    assert!(!c.is_broken());
    c.set_speed(10.0, 2.0)?;
    h.join().unwrap();
    Ok(())
}

#[test]
fn short_reply_then_close_is_a_typed_error() {
    // get_pose answered with the ack and 3 of 28 payload bytes, then the socket closes.
    let (addr, _rx, h) = scripted_server(2, hex("0001 42C800"), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    let e = c.get_pose().unwrap_err();
    assert!(
        matches!(
            e,
            AbbError::ShortReply {
                got: 5,
                expected: 30,
                ..
            }
        ),
        "{e}"
    );
    // The stream is out of step now: later commands are refused without a byte sent.
    assert!(matches!(c.get_pose(), Err(AbbError::Broken(_))));
    h.join().unwrap();
}

#[test]
fn short_reply_then_stall_times_out() {
    let (addr, _rx, h) = scripted_server(2, hex("0001 42C800"), Duration::from_millis(600));
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    let e = c.get_pose().unwrap_err();
    assert!(
        matches!(
            e,
            AbbError::Timeout {
                got: 5,
                expected: 30,
                ..
            }
        ),
        "{e}"
    );
    h.join().unwrap();
}

#[test]
fn silent_server_times_out_and_closed_server_is_disconnected() {
    let (addr, _rx, h) = scripted_server(2, Vec::new(), Duration::from_millis(600));
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    let e = c.get_joint_angles().unwrap_err();
    assert!(matches!(e, AbbError::Timeout { got: 0, .. }), "{e}");
    h.join().unwrap();

    let (addr, _rx, h) = scripted_server(2, Vec::new(), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    let e = c.get_pose().unwrap_err();
    assert!(matches!(e, AbbError::Disconnected { .. }), "{e}");
    h.join().unwrap();
}

#[test]
fn bad_ack_and_bad_image_size_are_errors() {
    let (addr, _rx, h) = scripted_server(2, hex("0007"), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    assert!(matches!(
        c.get_pose(),
        Err(AbbError::BadAck { value: 7, .. })
    ));
    h.join().unwrap();

    let (addr, _rx, h) = scripted_server(2, hex("0001 FFFF FFFF"), Duration::ZERO);
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    assert!(matches!(
        c.emu_read_image(),
        Err(AbbError::InvalidReply { .. })
    ));
    h.join().unwrap();
}

#[test]
fn non_finite_parameters_are_refused_before_a_byte_is_sent() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let h = thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.set_read_timeout(Some(Duration::from_millis(300)))
            .unwrap();
        let mut buf = Vec::new();
        let _ = s.read_to_end(&mut buf);
        buf
    });
    let mut c = AbbClient::connect(&addr, fast()).unwrap();
    let mut p = pose_b();
    p.x_mm = f64::NAN;
    assert!(matches!(
        c.move_linear(&p),
        Err(AbbError::NonFinite {
            command: "move_linear"
        })
    ));
    drop(c);
    // Only the goodbye that dropping the client sends.
    assert_eq!(h.join().unwrap(), Request::Close.encode());
}

#[test]
fn connection_refused_is_a_typed_error() {
    // Bind then drop to get a port nobody listens on.
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let e = AbbClient::connect(&format!("127.0.0.1:{port}"), fast()).unwrap_err();
    assert!(matches!(e, AbbError::Connect { .. }), "{e}");
}
