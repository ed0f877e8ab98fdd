//! Formats harness [`Record`]s: one JSON object per line, or an aligned text table.

use std::fmt::Write;

use super::harness::Record;

impl Record {
    /// The record as one line of JSON with the fields `kernel`, `dtype`, `shape`, `threads`,
    /// `value`, `unit`, `peak`, `ratio`, `seconds`, `calls`, `isa` (missing peaks are `null`).
    pub fn to_json(&self) -> String {
        format!(
            "{{\"kernel\":{},\"dtype\":{},\"shape\":{},\"threads\":{},\"value\":{},\"unit\":{},\
             \"peak\":{},\"ratio\":{},\"seconds\":{},\"calls\":{},\"isa\":{},\"cpu\":{}}}",
            json_str(&self.kernel),
            json_str(&self.dtype),
            json_str(&self.shape),
            self.threads,
            json_num(Some(self.value)),
            json_str(self.unit),
            json_num(self.peak),
            json_num(self.ratio),
            json_num(Some(self.seconds)),
            self.calls,
            json_str(self.isa),
            json_str(&crate::cpu_model()),
        )
    }
}

/// A JSON string literal.
fn json_str(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            c if u32::from(c) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A JSON number, or `null` for a missing or non-finite value.
fn json_num(v: Option<f64>) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v}"),
        _ => "null".to_string(),
    }
}

/// The records as an aligned table with a header line.
pub fn table(records: &[Record]) -> String {
    let header = [
        "kernel", "dtype", "shape", "threads", "value", "unit", "peak", "ratio",
    ];
    let opt =
        |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    let rows: Vec<[String; 8]> = records
        .iter()
        .map(|r| {
            [
                r.kernel.clone(),
                r.dtype.clone(),
                r.shape.clone(),
                r.threads.to_string(),
                format!("{:.1}", r.value),
                r.unit.to_string(),
                opt(r.peak, 1),
                opt(r.ratio, 3),
            ]
        })
        .collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.len());
        }
    }
    let mut out = String::new();
    let mut line = |cells: &[&str]| {
        for (i, (cell, w)) in cells.iter().zip(widths).enumerate() {
            // Text columns left-aligned, numbers right-aligned.
            let _ = if i < 3 || i == 5 {
                write!(out, "{cell:<w$}  ")
            } else {
                write!(out, "{cell:>w$}  ")
            };
        }
        out.truncate(out.trim_end().len());
        out.push('\n');
    };
    line(&header);
    for row in &rows {
        line(&row.each_ref().map(String::as_str));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> Record {
        Record {
            kernel: "layernorm".into(),
            dtype: "f32".into(),
            shape: "rows=2 \"q\"".into(),
            threads: 2,
            value: 12.5,
            unit: "GB/s",
            peak: Some(25.0),
            ratio: Some(0.5),
            seconds: 0.25,
            calls: 4,
            isa: "avx512",
        }
    }

    #[test]
    fn json_line_has_the_fields_and_escapes_strings() {
        let json = record().to_json();
        let cpu = json_str(&crate::cpu_model());
        assert_eq!(
            json,
            format!(
                "{{\"kernel\":\"layernorm\",\"dtype\":\"f32\",\"shape\":\"rows=2 \\\"q\\\"\",\
                 \"threads\":2,\"value\":12.5,\"unit\":\"GB/s\",\"peak\":25,\"ratio\":0.5,\
                 \"seconds\":0.25,\"calls\":4,\"isa\":\"avx512\",\"cpu\":{cpu}}}"
            )
        );
        assert!(!crate::cpu_model().is_empty());
        let missing = Record {
            peak: None,
            ratio: None,
            ..record()
        };
        assert!(missing.to_json().contains("\"peak\":null,\"ratio\":null"));
    }

    #[test]
    fn table_aligns_columns() {
        let text = table(&[
            record(),
            Record {
                kernel: "gemm".into(),
                ..record()
            },
        ]);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3);
        let col = |l: &str| l.find("f32").unwrap();
        assert_eq!(col(lines[1]), col(lines[2]));
        assert!(lines[1].ends_with("0.500"));
    }
}
