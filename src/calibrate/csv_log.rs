//! Chassis-test CSV parsing from `&str`: the time-series log (`time_s,track,wheel_speed_rad_s,track_speed_mps`) and the reduced points table, with file and line in every error.
//!
//! Columns are found by header name, so their order is free and extra columns are ignored.
//! `#` starts a comment line; surrounding whitespace of fields is trimmed.

use super::steady::SteadyPoint;
use super::{CalibrateError, track_name};
use crate::inputs::Track;

/// Header of a time-series chassis-test log (the required columns, in the generator's order).
pub const LOG_COLUMNS: &str = "time_s,track,wheel_speed_rad_s,track_speed_mps";
/// Required columns of a reduced table of steady points; optional: `wheel_speed_std_rad_s`,
/// `track_speed_std_mps`, `samples`.
pub const POINT_COLUMNS: &str = "track,wheel_speed_rad_s,track_speed_mps";

const EXPECTED: &str = "a header with time_s,track,wheel_speed_rad_s,track_speed_mps (chassis-test log) or track,wheel_speed_rad_s,track_speed_mps (reduced points)";

/// What a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InputKind {
    /// A time series when the header has `time_s`, else a table of points.
    #[default]
    Auto,
    /// A time series of samples; steady segments are detected.
    Log,
    /// Already reduced points, one per row (a `time_s` column is ignored).
    Points,
}

impl InputKind {
    pub fn as_str(self) -> &'static str {
        match self {
            InputKind::Auto => "auto",
            InputKind::Log => "log",
            InputKind::Points => "points",
        }
    }
}

/// One measured sample of one track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// 1-based line in the file.
    pub line: usize,
    pub time_s: f64,
    pub wheel_speed_rad_s: f64,
    pub track_speed_mps: f64,
}

/// A parsed file: samples per track (time order) or points per track (file order).
#[derive(Debug, Clone, PartialEq)]
pub enum ParsedLog {
    Samples {
        left: Vec<Sample>,
        right: Vec<Sample>,
    },
    Points {
        left: Vec<SteadyPoint>,
        right: Vec<SteadyPoint>,
    },
}

impl ParsedLog {
    /// Data rows of both tracks.
    pub fn rows(&self) -> usize {
        match self {
            ParsedLog::Samples { left, right } => left.len() + right.len(),
            ParsedLog::Points { left, right } => left.len() + right.len(),
        }
    }

    /// `Log` or `Points` (never `Auto`).
    pub fn kind(&self) -> InputKind {
        match self {
            ParsedLog::Samples { .. } => InputKind::Log,
            ParsedLog::Points { .. } => InputKind::Points,
        }
    }
}

struct Columns {
    time: Option<usize>,
    track: usize,
    wheel: usize,
    speed: usize,
    wheel_std: Option<usize>,
    speed_std: Option<usize>,
    samples: Option<usize>,
}

/// Parses one file; `origin` (usually the path) prefixes every error, with the 1-based line.
pub fn parse_log(text: &str, origin: &str, kind: InputKind) -> Result<ParsedLog, CalibrateError> {
    let header_line = text
        .lines()
        .position(|l| {
            let t = l.trim();
            !t.is_empty() && !t.starts_with('#')
        })
        .map_or(1, |i| i + 1);
    // Lines from byte offsets: the csv crate's own line counter skips comment lines.
    let line_starts: Vec<usize> = std::iter::once(0)
        .chain(text.match_indices('\n').map(|(i, _)| i + 1))
        .collect();
    let lines: Vec<&str> = text.split('\n').collect();
    // A record's position may be the start of comment or blank lines the reader skipped.
    let line_of = |p: &csv::Position| {
        let mut line = line_starts.partition_point(|&s| s as u64 <= p.byte());
        while let Some(l) = lines.get(line.wrapping_sub(1)) {
            let t = l.trim();
            if !(t.is_empty() || t.starts_with('#')) || line >= lines.len() {
                break;
            }
            line += 1;
        }
        line
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .flexible(false)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| csv_error(origin, header_line, &e))?
        .clone();
    let find = |name: &str| header.iter().position(|h| h.eq_ignore_ascii_case(name));
    let require = |name: &'static str| {
        find(name).ok_or_else(|| CalibrateError::MissingColumn {
            origin: origin.to_string(),
            line: header_line,
            column: name,
            expected: EXPECTED,
        })
    };
    let kind = match kind {
        InputKind::Auto if find("time_s").is_some() => InputKind::Log,
        InputKind::Auto => InputKind::Points,
        k => k,
    };
    let cols = Columns {
        time: match kind {
            InputKind::Log => Some(require("time_s")?),
            _ => None,
        },
        track: require("track")?,
        wheel: require("wheel_speed_rad_s")?,
        speed: require("track_speed_mps")?,
        wheel_std: find("wheel_speed_std_rad_s"),
        speed_std: find("track_speed_std_mps"),
        samples: find("samples"),
    };
    let mut samples: [Vec<Sample>; 2] = [Vec::new(), Vec::new()];
    let mut points: [Vec<SteadyPoint>; 2] = [Vec::new(), Vec::new()];
    // (time, line) of the previous row overall and of each track.
    let mut previous: Option<(f64, usize)> = None;
    let mut previous_track: [Option<(f64, usize)>; 2] = [None, None];
    for record in reader.records() {
        let record = record.map_err(|e| {
            let line = e.position().map_or(header_line, line_of);
            csv_error(origin, line, &e)
        })?;
        let line = record.position().map_or(0, line_of);
        let field = |i: usize| record.get(i).unwrap_or("");
        let number = |i: usize, column: &'static str| parse_number(field(i), column, origin, line);
        let track = parse_track(field(cols.track), origin, line)?;
        let k = track_index(track);
        let wheel_speed_rad_s = number(cols.wheel, "wheel_speed_rad_s")?;
        let track_speed_mps = number(cols.speed, "track_speed_mps")?;
        match cols.time {
            Some(tc) => {
                let time_s = number(tc, "time_s")?;
                if let Some((previous_s, previous_line)) = previous
                    && time_s < previous_s
                {
                    return Err(CalibrateError::TimeNotMonotone {
                        origin: origin.to_string(),
                        line,
                        time_s,
                        previous_s,
                        previous_line,
                    });
                }
                if let Some((previous_s, previous_line)) = previous_track[k]
                    && time_s <= previous_s
                {
                    return Err(CalibrateError::DuplicateTime {
                        origin: origin.to_string(),
                        line,
                        time_s,
                        track: track_name(track),
                        previous_line,
                    });
                }
                previous = Some((time_s, line));
                previous_track[k] = Some((time_s, line));
                samples[k].push(Sample {
                    line,
                    time_s,
                    wheel_speed_rad_s,
                    track_speed_mps,
                });
            }
            None => {
                let optional = |c: Option<usize>, column: &'static str| match c {
                    Some(i) if !field(i).is_empty() => number(i, column).map(Some),
                    _ => Ok(None),
                };
                let wheel_std = optional(cols.wheel_std, "wheel_speed_std_rad_s")?;
                let speed_std = optional(cols.speed_std, "track_speed_std_mps")?;
                for (column, v) in [
                    ("wheel_speed_std_rad_s", wheel_std),
                    ("track_speed_std_mps", speed_std),
                ] {
                    if let Some(v) = v
                        && v < 0.0
                    {
                        return Err(CalibrateError::Csv {
                            origin: origin.to_string(),
                            line,
                            message: format!("{column} = {v} is negative; expected >= 0"),
                        });
                    }
                }
                let n = match optional(cols.samples, "samples")? {
                    None => 1,
                    Some(n) if n >= 1.0 && n.fract() == 0.0 && n <= 1e9 => n as usize,
                    Some(n) => {
                        return Err(CalibrateError::Csv {
                            origin: origin.to_string(),
                            line,
                            message: format!(
                                "samples = {n} is invalid; expected a whole number >= 1"
                            ),
                        });
                    }
                };
                points[k].push(SteadyPoint {
                    origin: origin.to_string(),
                    first_line: line,
                    last_line: line,
                    start_s: None,
                    end_s: None,
                    samples: n,
                    wheel_speed_rad_s,
                    wheel_speed_std_rad_s: wheel_std,
                    track_speed_mps,
                    track_speed_std_mps: speed_std,
                });
            }
        }
    }
    let [left, right] = samples;
    let [left_points, right_points] = points;
    let parsed = match kind {
        InputKind::Log => ParsedLog::Samples { left, right },
        _ => ParsedLog::Points {
            left: left_points,
            right: right_points,
        },
    };
    if parsed.rows() == 0 {
        return Err(CalibrateError::NoData {
            origin: origin.to_string(),
        });
    }
    Ok(parsed)
}

pub(crate) fn track_index(track: Track) -> usize {
    match track {
        Track::Left => 0,
        Track::Right => 1,
    }
}

fn parse_track(value: &str, origin: &str, line: usize) -> Result<Track, CalibrateError> {
    if value.eq_ignore_ascii_case("left") {
        Ok(Track::Left)
    } else if value.eq_ignore_ascii_case("right") {
        Ok(Track::Right)
    } else {
        Err(CalibrateError::UnknownTrack {
            origin: origin.to_string(),
            line,
            value: value.to_string(),
        })
    }
}

fn parse_number(
    value: &str,
    column: &'static str,
    origin: &str,
    line: usize,
) -> Result<f64, CalibrateError> {
    let v: f64 = value.parse().map_err(|_| CalibrateError::BadNumber {
        origin: origin.to_string(),
        line,
        column,
        value: value.to_string(),
    })?;
    if !v.is_finite() {
        tracing::warn!(
            origin,
            line,
            column,
            value,
            "non-finite value in chassis log"
        );
        return Err(CalibrateError::NonFinite {
            origin: origin.to_string(),
            line,
            column,
            value: v,
        });
    }
    Ok(v)
}

fn csv_error(origin: &str, line: usize, e: &csv::Error) -> CalibrateError {
    let message = match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields, but the header has {expected_len}"),
        csv::ErrorKind::Utf8 { .. } => "not UTF-8 text".to_string(),
        _ => e.to_string(),
    };
    CalibrateError::Csv {
        origin: origin.to_string(),
        line,
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(text: &str, kind: InputKind) -> ParsedLog {
        match parse_log(text, "t.csv", kind) {
            Ok(p) => p,
            Err(e) => panic!("{e}"),
        }
    }

    fn err(text: &str) -> String {
        match parse_log(text, "bad.csv", InputKind::Auto) {
            Ok(p) => panic!("accepted {p:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn log_with_extra_columns_comments_and_any_order() {
        let text = "# chassis test 2025-03-01\n\
                    track, time_s ,wheel_speed_rad_s,track_speed_mps,temp_c\n\
                    left,0.0,1.0,0.32,4\n\
                    right,0.0,1.1,0.33,4\n\
                    # a note\n\
                    LEFT,0.1,1.0,0.31,4\n\
                    right,0.1,1.1,0.34,4\n";
        let ParsedLog::Samples { left, right } = ok(text, InputKind::Auto) else {
            panic!("not a log")
        };
        assert_eq!(left.len(), 2);
        assert_eq!(right.len(), 2);
        assert_eq!(
            left[1],
            Sample {
                line: 6,
                time_s: 0.1,
                wheel_speed_rad_s: 1.0,
                track_speed_mps: 0.31
            }
        );
        assert_eq!(right[0].line, 4);
    }

    #[test]
    fn points_table_with_optional_spread() {
        let text = "track,wheel_speed_rad_s,track_speed_mps,track_speed_std_mps,samples\n\
                    left,1.0,0.33,0.002,80\n\
                    right,1.0,0.34,,\n";
        let p = ok(text, InputKind::Auto);
        assert_eq!(p.kind(), InputKind::Points);
        let ParsedLog::Points { left, right } = p else {
            panic!("not points")
        };
        assert_eq!(left[0].samples, 80);
        assert_eq!(left[0].track_speed_std_mps, Some(0.002));
        assert_eq!(right[0].samples, 1);
        assert_eq!(right[0].track_speed_std_mps, None);
        assert_eq!((right[0].first_line, right[0].last_line), (3, 3));
        // A log read as points on request: time_s is ignored.
        let log = "time_s,track,wheel_speed_rad_s,track_speed_mps\n5,left,2.0,0.66\n";
        assert_eq!(ok(log, InputKind::Points).kind(), InputKind::Points);
    }

    #[test]
    fn bad_logs_name_file_line_and_problem() {
        let h = "time_s,track,wheel_speed_rad_s,track_speed_mps\n";
        let cases = [
            (
                "time_s,track,wheel_speed_rad_s\n0,left,1\n".to_string(),
                "bad.csv: line 1: missing column \"track_speed_mps\"",
            ),
            (
                format!(
                    "# c\n\n{}",
                    "time_s,side,wheel_speed_rad_s,track_speed_mps\n0,left,1,1\n"
                ),
                "bad.csv: line 3: missing column \"track\"",
            ),
            (
                format!("{h}0,left,1,0.3\n0,middle,1,0.3\n"),
                "bad.csv: line 3: track = \"middle\" is not a track; expected left or right",
            ),
            (
                format!("{h}0,left,1,0.3\n0.1,left,NaN,0.3\n"),
                "bad.csv: line 3: wheel_speed_rad_s = NaN is not finite",
            ),
            (
                format!("{h}0,left,1,inf\n"),
                "bad.csv: line 2: track_speed_mps = inf is not finite",
            ),
            (
                format!("{h}0,left,1,fast\n"),
                "bad.csv: line 2: track_speed_mps = \"fast\" is not a number",
            ),
            (
                format!("{h}0,left,1,0.3\n0.2,right,1,0.3\n0.1,left,1,0.3\n"),
                "bad.csv: line 4: time_s = 0.1 is earlier than time_s = 0.2 on line 3",
            ),
            (
                format!("{h}0,left,1,0.3\n0,left,1,0.3\n"),
                "bad.csv: line 3: time_s = 0 repeats the left sample of line 2",
            ),
            (
                format!("{h}0,left,1,0.3\n0.1,left,1\n"),
                "bad.csv: line 3: 3 fields, but the header has 4",
            ),
            (h.to_string(), "bad.csv: no data rows"),
            (
                "track,wheel_speed_rad_s,track_speed_mps,samples\nleft,1,0.3,2.5\n".to_string(),
                "bad.csv: line 2: samples = 2.5 is invalid",
            ),
        ];
        for (text, want) in cases {
            let msg = err(&text);
            assert!(msg.contains(want), "{want:?} not in {msg:?}");
        }
    }
}
