//! One entry point for an uploaded file: JSON lines, CSV or NPZ, tabular (integer states) or
//! continuous (vector states). JSON lines and CSV say which by their first row (`state` an
//! array) or header (`state_0` columns); NPZ is always continuous.

use crate::vocabulary::DatasetKind;
use std::io::{BufRead, BufReader, Cursor, Read};

use super::continuous::{self, ContinuousDataset};
use super::dataset::{self, err, malformed, DatasetError, Dimensions, TabularDataset};
use super::limits::DatasetLimits;

crate::word! {
    /// The file format of an upload.
    "format",
    pub enum UploadFormat {
        Jsonl = "jsonl",
        Csv = "csv",
        Npz = "npz",
    }
}

/// A validated upload of either kind.
#[derive(Debug, Clone, PartialEq)]
pub enum UploadedDataset {
    Tabular(TabularDataset),
    Continuous(ContinuousDataset),
}

impl UploadedDataset {
    pub fn kind(&self) -> DatasetKind {
        match self {
            UploadedDataset::Tabular(_) => DatasetKind::Tabular,
            UploadedDataset::Continuous(_) => DatasetKind::Continuous,
        }
    }
}

/// Read lines up to and including the first non-blank one; returns them and that line. A
/// UTF-8 byte order mark at the start of the file (as Excel and some Windows tools write it) is
/// dropped, for JSON lines as for CSV.
fn head(reader: &mut impl BufRead) -> Result<(String, String), DatasetError> {
    let mut consumed = String::new();
    loop {
        let mut line = String::new();
        let n = reader
            .read_line(&mut line)
            .map_err(|e| malformed(0, "body", format!("cannot read: {e}")))?;
        if consumed.is_empty() {
            if let Some(rest) = line.strip_prefix('\u{feff}') {
                line = rest.to_string();
            }
        }
        consumed.push_str(&line);
        if n == 0 || !line.trim().is_empty() {
            return Ok((consumed, line));
        }
    }
}

fn continuous_only(dims: Dimensions) -> Result<(), DatasetError> {
    if dims.states.is_some() || dims.actions.is_some() {
        let field = if dims.states.is_some() { "states" } else { "actions" };
        return Err(err(
            0,
            field,
            "only tabular datasets take `states` and `actions`; this one has vector states",
        ));
    }
    Ok(())
}

/// Parse and validate an uploaded file, within `limits`.
pub fn parse_upload(
    file: std::fs::File,
    format: UploadFormat,
    dims: Dimensions,
    limits: &DatasetLimits,
) -> Result<UploadedDataset, DatasetError> {
    if format == UploadFormat::Npz {
        continuous_only(dims)?;
        return continuous::parse_npz(file, limits).map(UploadedDataset::Continuous);
    }
    let mut reader = BufReader::with_capacity(1 << 20, file);
    let (consumed, first) = head(&mut reader)?;
    let whole = Cursor::new(consumed.into_bytes()).chain(reader);
    match format {
        UploadFormat::Jsonl if continuous::is_continuous_row(&first) => {
            continuous_only(dims)?;
            continuous::parse_jsonl(whole, limits).map(UploadedDataset::Continuous)
        }
        UploadFormat::Jsonl => dataset::parse_jsonl(whole, dims, limits).map(UploadedDataset::Tabular),
        UploadFormat::Csv if first.split(',').any(|h| h.trim() == "state_0") => {
            continuous_only(dims)?;
            continuous::parse_csv(whole, limits).map(UploadedDataset::Continuous)
        }
        _ => dataset::parse_csv(whole, dims, limits).map(UploadedDataset::Tabular),
    }
}
