//! `pcdNNNNcpos.txt` / `pcdNNNNcneg.txt`: one corner "x y" per line (x = column, y = row),
//! four lines per rectangle. Real files have CRLF endings and trailing spaces, some have NaN
//! corners (that rectangle is dropped) and some are empty.

use crate::error::DataError;
use grasp_core::{Point, Rectangle};
use std::path::Path;

/// Parses a rectangle file's text. `path` only names the file in errors.
pub fn parse_rectangles(text: &str, path: &Path) -> Result<Vec<Rectangle>, DataError> {
    let err = |line: usize, msg: String| DataError::Parse { path: path.to_path_buf(), line, msg };
    let mut rects = Vec::new();
    let mut corners: Vec<Point> = Vec::with_capacity(4);
    let mut first_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let mut it = line.split_whitespace();
        let (Some(xs), Some(ys), None) = (it.next(), it.next(), it.next()) else {
            return Err(err(line_no, format!("expected two numbers \"x y\", found {line:?}")));
        };
        let parse = |s: &str| s.parse::<f64>().map_err(|_| err(line_no, format!("not a number: {s:?}")));
        let (x, y) = (parse(xs)?, parse(ys)?);
        if x.is_infinite() || y.is_infinite() {
            return Err(err(line_no, format!("infinite coordinate in {line:?}")));
        }
        if corners.is_empty() {
            first_line = line_no;
        }
        corners.push(Point::new(x, y));
        if corners.len() == 4 {
            if corners.iter().all(|p| !p.x.is_nan() && !p.y.is_nan()) {
                rects.push(Rectangle { corners: [corners[0], corners[1], corners[2], corners[3]] });
            }
            corners.clear();
        }
    }
    if !corners.is_empty() {
        return Err(err(first_line, format!("incomplete rectangle: {} of 4 corners before the end of the file", corners.len())));
    }
    Ok(rects)
}

/// Reads and parses a rectangle file.
pub fn read_rectangles(path: &Path) -> Result<Vec<Rectangle>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_rectangles(&text, path)
}

/// Writes rectangles in the original Cornell formatting (CRLF, trailing space after the first
/// three corners of each rectangle).
pub fn format_rectangles(rects: &[Rectangle]) -> String {
    let mut s = String::new();
    for r in rects {
        for (i, p) in r.corners.iter().enumerate() {
            let sp = if i < 3 { " " } else { "" };
            s.push_str(&format!("{} {}{sp}\r\n", trim_num(p.x), trim_num(p.y)));
        }
    }
    s
}

fn trim_num(v: f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s.is_empty() || s == "-" { "0".into() } else { s.to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("pcd0001cpos.txt")
    }

    #[test]
    fn crlf_trailing_spaces_and_nan_rectangles() {
        let text = "310 269.716 \r\n313 301 \r\n341 298 \r\n338 266.716\r\n281 269.267 \r\nNaN NaN \r\n300 304 \r\n302 270.267\r\n1 2 \r\n3 4 \r\n5 6 \r\n7 8\r\n";
        let r = parse_rectangles(text, p()).unwrap();
        assert_eq!(r.len(), 2, "the NaN rectangle is dropped");
        assert_eq!(r[0].corners[0], Point::new(310.0, 269.716));
        assert_eq!(r[1].corners[3], Point::new(7.0, 8.0));
    }

    #[test]
    fn empty_file_has_no_rectangles() {
        assert!(parse_rectangles("", p()).unwrap().is_empty());
        assert!(parse_rectangles("\r\n\r\n", p()).unwrap().is_empty());
    }

    #[test]
    fn errors_name_file_and_line() {
        let e = parse_rectangles("1 2\n3 4\n5 x\n7 8\n", p()).unwrap_err().to_string();
        assert_eq!(e, "pcd0001cpos.txt:3: not a number: \"x\"");
        let e = parse_rectangles("1 2\n3 4 5\n", p()).unwrap_err().to_string();
        assert!(e.starts_with("pcd0001cpos.txt:2: expected two numbers"), "{e}");
        let e = parse_rectangles("1 2\n3 4\n5 6\n7 8\n9 9\n", p()).unwrap_err().to_string();
        assert!(e.starts_with("pcd0001cpos.txt:5: incomplete rectangle: 1 of 4"), "{e}");
    }

    #[test]
    fn format_round_trips() {
        let text = "310 269.716 \r\n313 301 \r\n341 298 \r\n338 266.716\r\n";
        let r = parse_rectangles(text, p()).unwrap();
        assert_eq!(format_rectangles(&r), text);
    }
}
