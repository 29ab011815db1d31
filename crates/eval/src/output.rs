//! Formatting helpers shared by the table and the comparison: numbers with a fixed precision
//! ("–" when a statistic has no sample), Markdown tables, CSV quoting, file-name slugs.

/// `value` with `decimals` decimals, or "–" for `None` / non-finite.
pub fn fmt_opt(value: Option<f64>, decimals: usize) -> String {
    match value {
        Some(v) if v.is_finite() => format!("{v:.decimals$}"),
        _ => "–".into(),
    }
}

/// A time in ms: two decimals below 10 ms, one above (the paper prints 0.28 and 4543).
pub fn fmt_ms(value: Option<f64>) -> String {
    match value {
        Some(v) if v.is_finite() && v.abs() < 10.0 => format!("{v:.2}"),
        other => fmt_opt(other, 1),
    }
}

/// A CSV field: plain when it holds no comma, quote or newline; otherwise quoted with inner
/// quotes doubled (RFC 4180).
pub fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// A numeric CSV field: full precision, empty for `None` / non-finite.
pub fn csv_number(value: Option<f64>) -> String {
    match value {
        Some(v) if v.is_finite() => format!("{v}"),
        _ => String::new(),
    }
}

/// One CSV line (no trailing newline).
pub fn csv_line<S: AsRef<str>>(fields: &[S]) -> String {
    fields
        .iter()
        .map(|f| csv_field(f.as_ref()))
        .collect::<Vec<_>>()
        .join(",")
}

/// A Markdown table from a header and rows (pipes in cells are escaped).
pub fn markdown_table<S: AsRef<str>>(header: &[S], rows: &[Vec<String>]) -> String {
    let cell = |s: &str| s.replace('|', "\\|");
    let mut out = String::new();
    out.push_str("| ");
    out.push_str(
        &header
            .iter()
            .map(|h| cell(h.as_ref()))
            .collect::<Vec<_>>()
            .join(" | "),
    );
    out.push_str(" |\n|");
    for _ in header {
        out.push_str("---|");
    }
    out.push('\n');
    for row in rows {
        out.push_str("| ");
        out.push_str(&row.iter().map(|c| cell(c)).collect::<Vec<_>>().join(" | "));
        out.push_str(" |\n");
    }
    out
}

/// A file-name-safe slug: lowercase ASCII letters and digits, runs of anything else become
/// one `-`; "row" when nothing is left.
pub fn slug(text: &str) -> String {
    let mut out = String::new();
    for c in text.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.ends_with('-') && !out.is_empty() {
            out.push('-');
        }
    }
    let trimmed = out.trim_matches('-').to_string();
    if trimmed.is_empty() {
        "row".into()
    } else {
        trimmed
    }
}
