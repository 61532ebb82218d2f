//! A CSV of per-iteration scalars. The header is fixed by the first row; a key that appears only
//! later is reported once and left out, a key missing from a row leaves its cell empty.

use std::collections::BTreeSet;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::{Result, RlError};

pub struct CsvLogger {
    path: PathBuf,
    out: BufWriter<File>,
    columns: Option<Vec<String>>,
    warned: BTreeSet<String>,
}

impl CsvLogger {
    /// Creates (truncates) `path`.
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|e| RlError::io(&path, e))?;
        Ok(Self {
            path,
            out: BufWriter::new(file),
            columns: None,
            warned: BTreeSet::new(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn write_row(&mut self, row: &[(String, f64)]) -> Result<()> {
        let io = |p: &Path, e| RlError::io(p, e);
        if self.columns.is_none() {
            let cols: Vec<String> = row.iter().map(|(k, _)| k.clone()).collect();
            writeln!(
                self.out,
                "{}",
                cols.iter().map(|c| escape(c)).collect::<Vec<_>>().join(",")
            )
            .map_err(|e| io(&self.path, e))?;
            self.columns = Some(cols);
        }
        let cols = self.columns.as_deref().unwrap_or(&[]);
        for (k, _) in row {
            if !cols.contains(k) && self.warned.insert(k.clone()) {
                tracing::warn!(file = %self.path.display(), column = %k, "scalar not in the CSV header; left out");
            }
        }
        let cells: Vec<String> = cols
            .iter()
            .map(|c| {
                row.iter()
                    .find(|(k, _)| k == c)
                    .map(|(_, v)| format!("{v}"))
                    .unwrap_or_default()
            })
            .collect();
        writeln!(self.out, "{}", cells.join(",")).map_err(|e| io(&self.path, e))?;
        self.out.flush().map_err(|e| io(&self.path, e))
    }
}

fn escape(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}
