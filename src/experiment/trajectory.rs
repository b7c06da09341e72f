//! `trajectory.csv`: one row a step, streamed and flushed as the lap runs, whole rows only
//! (a row that cannot be written whole is cut back).

use crate::backend::FramePhysics;
use controller::ServoRecord;
use shapes::Contour;

/// The header of `trajectory.csv` (the last four columns: the simulator's physics at the
/// frame, empty on hardware).
const TRAJECTORY_HEADER: [&str; 22] = [
    "step",
    "x_mm",
    "y_mm",
    "yaw_deg",
    "true_x_mm",
    "true_yaw_deg",
    "raw_x_mm",
    "raw_yaw_deg",
    "raw_var_x_mm2",
    "raw_var_yaw_deg2",
    "filtered_x_mm",
    "filtered_yaw_deg",
    "filtered_var_x_mm2",
    "filtered_var_yaw_deg2",
    "progress_mm",
    "step_ms",
    "contour_distance_mm",
    "frames",
    "press_depth_mm",
    "surface_height_mm",
    "released_pins",
    "release_event",
];

/// `trajectory.csv`, written as the run goes: the header first, then one row per finished
/// step, flushed at once, so a run stopped in any way (an error, a signal, a kill) leaves
/// every finished step on disk. Each row is formatted whole in memory and written with one
/// call; should the write fail part-way (a full disk), the file is cut back to the rows
/// before it, so it never ends in half a row. Empty cells where a value is unknown (no
/// truth on hardware, no estimate, filter off).
pub(crate) struct TrajectoryWriter<W: RowSink> {
    out: W,
    /// Bytes of whole rows written so far.
    len: u64,
}

/// Where [`TrajectoryWriter`] writes: a file, or memory in tests; `cut` drops bytes past
/// `len` after a failed write.
pub(crate) trait RowSink: std::io::Write {
    fn cut(&mut self, len: u64) -> std::io::Result<()>;
}

impl RowSink for std::fs::File {
    fn cut(&mut self, len: u64) -> std::io::Result<()> {
        use std::io::Seek;
        self.set_len(len)?;
        self.seek(std::io::SeekFrom::Start(len)).map(drop)
    }
}

impl RowSink for &mut Vec<u8> {
    fn cut(&mut self, len: u64) -> std::io::Result<()> {
        self.truncate(len as usize);
        Ok(())
    }
}

impl<W: RowSink> TrajectoryWriter<W> {
    /// Write the header to `out`.
    pub fn new(out: W) -> Result<Self, csv::Error> {
        let mut w = Self { out, len: 0 };
        w.write_cells(TRAJECTORY_HEADER.iter().map(|s| s.to_string()))?;
        Ok(w)
    }

    fn write_cells(&mut self, cells: impl IntoIterator<Item = String>) -> Result<(), csv::Error> {
        let mut csv = crate::io::csv_writer();
        csv.write_record(cells)?;
        let bytes = crate::io::csv_bytes(csv)?;
        let written = self.out.write_all(&bytes).and_then(|()| self.out.flush());
        if let Err(e) = written {
            let _ = self.out.cut(self.len);
            return Err(e.into());
        }
        self.len += bytes.len() as u64;
        Ok(())
    }

    /// Append (and flush) the row of one step, with the simulator's physics at its frame
    /// where known.
    pub fn row(
        &mut self,
        r: &ServoRecord,
        contour: &dyn Contour,
        physics: Option<&FramePhysics>,
    ) -> Result<(), csv::Error> {
        let opt = |v: Option<f64>| v.map(|v| format!("{v:.6}")).unwrap_or_default();
        let count = |v: Option<usize>| v.map(|v| v.to_string()).unwrap_or_default();
        let cells = [
            r.step.to_string(),
            format!("{:.6}", r.pose.x_mm),
            format!("{:.6}", r.pose.y_mm),
            format!("{:.6}", r.pose.yaw_deg),
            opt(r.true_edge.map(|t| t.x_mm)),
            opt(r.true_edge.map(|t| t.yaw_deg)),
            opt(r.raw.map(|m| m.x_mm)),
            opt(r.raw.map(|m| m.yaw_deg)),
            opt(r.raw.map(|m| m.var_x_mm2)),
            opt(r.raw.map(|m| m.var_yaw_deg2)),
            opt(r.filtered.map(|m| m.x_mm)),
            opt(r.filtered.map(|m| m.yaw_deg)),
            opt(r.filtered.map(|m| m.var_x_mm2)),
            opt(r.filtered.map(|m| m.var_yaw_deg2)),
            format!("{:.6}", r.progress_mm),
            format!("{:.3}", r.step_ms),
            format!("{:.6}", contour.signed_distance(r.pose.position())),
            r.frames.to_string(),
            opt(physics.map(|p| p.press_depth_mm)),
            opt(physics.map(|p| p.surface_height_mm)),
            count(physics.map(|p| p.released_pins)),
            count(physics.map(|p| usize::from(p.release_event))),
        ];
        self.write_cells(cells)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::metrics::tests::outcome;

    #[test]
    fn trajectory_csv_has_the_documented_columns_and_empty_unknowns() -> Result<(), csv::Error> {
        let disk = shapes::Disk::default();
        let pose = shapes::Pose2::new(50.0, 0.0, 0.0);
        let mut bytes = Vec::new();
        let mut w = TrajectoryWriter::new(&mut bytes)?;
        for r in &outcome(&[pose]).records {
            w.row(r, &disk, None)?;
        }
        let text = String::from_utf8(bytes).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(TRAJECTORY_HEADER.join(",").as_str()));
        assert_eq!(
            lines.next(),
            Some("0,50.000000,0.000000,0.000000,,,,,,,,,,,0.000000,2.000,0.000000,1,,,,")
        );
        let mut bytes = Vec::new();
        {
            let mut w = TrajectoryWriter::new(&mut bytes)?;
            let p = FramePhysics {
                press_depth_mm: 3.25,
                surface_height_mm: 0.25,
                released_pins: 12,
                contact_pins: 40,
                release_event: true,
            };
            w.row(&outcome(&[pose]).records[0], &disk, Some(&p))?;
        }
        let text = String::from_utf8(bytes).unwrap();
        assert!(
            text.lines()
                .nth(1)
                .is_some_and(|l| l.ends_with(",3.250000,0.250000,12,1")),
            "{text}"
        );
        assert!(text.ends_with('\n') && !text.contains('\r'));
        Ok(())
    }

    /// Accepts `room` bytes, then fails as a full disk does.
    struct FullDisk {
        bytes: Vec<u8>,
        room: usize,
    }
    impl std::io::Write for FullDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.room - self.bytes.len());
            if n == 0 {
                return Err(std::io::Error::other("no space left on device"));
            }
            self.bytes.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    impl RowSink for FullDisk {
        fn cut(&mut self, len: u64) -> std::io::Result<()> {
            self.bytes.truncate(len as usize);
            Ok(())
        }
    }

    #[test]
    fn a_full_disk_never_leaves_half_a_trajectory_row() {
        // Issue 38: `servo --out` on a full filesystem left a half-written last row (10 of
        // 17 fields).
        let disk = shapes::Disk::default();
        let poses: Vec<_> = (0..3)
            .map(|i| shapes::Pose2::new(50.0, i as f64, 0.0))
            .collect();
        // The header and one row (~80 bytes) fit, the second row does not.
        let sink = FullDisk {
            bytes: Vec::new(),
            room: TRAJECTORY_HEADER.join(",").len() + 1 + 120,
        };
        let mut w = TrajectoryWriter::new(sink).unwrap();
        let mut failed = false;
        for r in &outcome(&poses).records {
            failed |= w.row(r, &disk, None).is_err();
        }
        assert!(failed, "the disk filled up");
        let text = String::from_utf8(w.out.bytes).unwrap();
        assert!(text.ends_with('\n'), "{text}");
        for line in text.lines() {
            assert_eq!(line.split(',').count(), TRAJECTORY_HEADER.len(), "{line}");
        }
    }
}
