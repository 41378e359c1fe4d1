//! JSON-lines batch processing: one request per input line, one result per output line.
//!
//! A line that fails (malformed JSON, NaN, a non-rotation...) produces
//! `{"line":N,"error":"..."}` on stdout, in its place, so outputs stay aligned with inputs,
//! and a message naming the line on stderr; processing goes on with the next line.

use std::io::{BufRead, Write};

use anyhow::Result;
use serde::{de::DeserializeOwned, Serialize};

/// What a batch run did.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(crate) struct BatchStats {
    pub(crate) ok: usize,
    pub(crate) failed: usize,
}

#[derive(Serialize)]
struct LineError<'a> {
    line: usize,
    error: &'a str,
}

fn malformed(line: &str, e: &serde_json::Error) -> String {
    let hint = if ["NaN", "Infinity", "nan", "inf"]
        .iter()
        .any(|w| line.contains(w))
    {
        " (JSON has no NaN or Infinity: every number must be finite)"
    } else {
        ""
    };
    format!("malformed request: {e}{hint}")
}

/// Runs `handle` on every non-blank line of `input`, writing one JSON line per request.
///
/// Returns an error only for I/O failures; per-line failures are counted.
pub(crate) fn run<Req, Resp, F>(
    command: &str,
    input: impl BufRead,
    out: &mut impl Write,
    err: &mut impl Write,
    mut handle: F,
) -> Result<BatchStats>
where
    Req: DeserializeOwned,
    Resp: Serialize,
    F: FnMut(Req) -> Result<Resp, String>,
{
    let mut stats = BatchStats::default();
    for (index, line) in input.lines().enumerate() {
        let number = index + 1;
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let result = serde_json::from_str::<Req>(&line)
            .map_err(|e| malformed(&line, &e))
            .and_then(&mut handle);
        match result {
            Ok(resp) => {
                serde_json::to_writer(&mut *out, &resp)?;
                stats.ok += 1;
            }
            Err(message) => {
                serde_json::to_writer(
                    &mut *out,
                    &LineError {
                        line: number,
                        error: &message,
                    },
                )?;
                writeln!(err, "flexpath {command}: line {number}: {message}")?;
                stats.failed += 1;
            }
        }
        out.write_all(b"\n")?;
    }
    out.flush()?;
    Ok(stats)
}
