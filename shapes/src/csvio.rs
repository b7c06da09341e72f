//! Reading `x_mm,y_mm` point lists from CSV files, with errors that name the file, the line
//! and the column.

use crate::ShapeError;
use nalgebra::Point2;
use std::path::Path;

/// Read the `x_mm` and `y_mm` columns of a CSV file with a header row (other columns are
/// ignored, column order is free). Every cell in those columns must be a finite number.
/// The largest |coordinate| a points CSV may hold, mm (1 km): beyond it the metrics'
/// areas and distances lose all precision.
pub(crate) const MAX_COORDINATE_MM: f64 = 1e6;

pub(crate) fn read_points_csv(path: &Path) -> Result<Vec<Point2<f64>>, ShapeError> {
    let shown = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|source| ShapeError::Io {
        path: shown.clone(),
        source,
    })?;
    read_points(file, &shown)
}

fn csv_err(path: &str, e: &csv::Error, column: &str) -> ShapeError {
    let line = e.position().map(|p| p.line()).unwrap_or(0);
    let message = match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("expected {expected_len} fields, found {len}"),
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8".to_string(),
        csv::ErrorKind::Io(io) => io.to_string(),
        _ => e.to_string(),
    };
    ShapeError::Csv {
        path: path.to_string(),
        line,
        column: column.to_string(),
        message,
    }
}

pub(crate) fn read_points<R: std::io::Read>(
    reader: R,
    path: &str,
) -> Result<Vec<Point2<f64>>, ShapeError> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        // Short or long rows are fine as long as the x_mm and y_mm cells are there; a
        // missing cell is reported by name below.
        .flexible(true)
        .from_reader(reader);
    let headers = rdr
        .headers()
        .map_err(|e| csv_err(path, &e, "header"))?
        .clone();
    let find = |name: &str| {
        headers
            .iter()
            .position(|h| h.trim_start_matches('\u{feff}') == name)
            .ok_or_else(|| ShapeError::MissingColumn {
                path: path.to_string(),
                column: name.to_string(),
            })
    };
    let ix = find("x_mm")?;
    let iy = find("y_mm")?;
    let mut out = Vec::new();
    let mut record = csv::StringRecord::new();
    loop {
        match rdr.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_err(path, &e, "(whole row)")),
        }
        let line = record.position().map(|p| p.line()).unwrap_or(0);
        let cell = |i: usize, name: &str| -> Result<f64, ShapeError> {
            let bad = |message: String| ShapeError::Csv {
                path: path.to_string(),
                line,
                column: name.to_string(),
                message,
            };
            let raw = match record.get(i) {
                Some(r) if !r.is_empty() => r,
                _ => return Err(bad("missing value".to_string())),
            };
            let v: f64 = raw
                .parse()
                .map_err(|_| bad(format!("'{raw}' is not a number")))?;
            if !v.is_finite() {
                Err(bad(format!("'{raw}' is not a finite number")))
            } else if v.abs() > MAX_COORDINATE_MM {
                Err(bad(format!(
                    "{raw} mm is beyond ±{MAX_COORDINATE_MM:e} mm (a coordinate that large \
                     leaves no precision for the metrics)"
                )))
            } else {
                Ok(v)
            }
        };
        out.push(Point2::new(cell(ix, "x_mm")?, cell(iy, "y_mm")?));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<Point2<f64>>, ShapeError> {
        read_points(text.as_bytes(), "t.csv")
    }

    #[test]
    fn reads_columns_in_any_order_and_ignores_others() -> Result<(), ShapeError> {
        let p = parse("step,y_mm,x_mm\n0,2,1\n1, 4 ,3\n")?;
        assert_eq!(p, vec![Point2::new(1.0, 2.0), Point2::new(3.0, 4.0)]);
        Ok(())
    }

    #[test]
    fn blank_lines_crlf_and_extra_cells_are_fine() -> Result<(), ShapeError> {
        let p = parse("x_mm,y_mm\r\n1,2\r\n\r\n3,4,extra\r\n\n")?;
        assert_eq!(p, vec![Point2::new(1.0, 2.0), Point2::new(3.0, 4.0)]);
        assert!(parse("x_mm,y_mm\n")?.is_empty());
        Ok(())
    }

    #[test]
    fn bad_cell_names_line_and_column() {
        let e = parse("x_mm,y_mm\n1,2\n3,abc\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.csv: line 3, column y_mm: 'abc' is not a number"
        );
        let e = parse("x_mm,y_mm\nNaN,2\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "t.csv: line 2, column x_mm: 'NaN' is not a finite number"
        );
        let e = parse("x_mm,y_mm\n1,2\n3\n").unwrap_err();
        assert_eq!(e.to_string(), "t.csv: line 3, column y_mm: missing value");
        let e = parse("x_mm,y_mm\n1,2\n,3\n").unwrap_err();
        assert_eq!(e.to_string(), "t.csv: line 3, column x_mm: missing value");
        let e = parse("x_mm,y_mm\n1,2\n1e300,0\n").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("t.csv: line 3, column x_mm: 1e300 mm is beyond"),
            "{e}"
        );
        let e = parse("x,y_mm\n1,2\n").unwrap_err();
        assert!(matches!(e, ShapeError::MissingColumn { ref column, .. } if column == "x_mm"));
    }
}
