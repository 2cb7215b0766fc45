//! Line-aware cursors shared by all parsers: every token knows its line and every binary read
//! its byte offset, so each error names exactly where a file is wrong.

use crate::error::{Error, Location};
use std::path::{Path, PathBuf};

/// Whitespace-separated tokens with line numbers; `comment` starts a comment to end of line.
pub struct Tokens<'a> {
    file: PathBuf,
    text: &'a str,
    pos: usize,
    line: usize,
    comment: Option<char>,
}

impl<'a> Tokens<'a> {
    pub fn new(file: &Path, text: &'a str, comment: Option<char>) -> Self {
        Tokens {
            file: file.to_path_buf(),
            text,
            pos: 0,
            line: 1,
            comment,
        }
    }

    pub fn line(&self) -> usize {
        self.line
    }

    pub fn err(&self, msg: impl Into<String>) -> Error {
        Error::Parse {
            file: self.file.clone(),
            at: Location::Line(self.line),
            msg: msg.into(),
        }
    }

    pub fn err_at(&self, line: usize, msg: impl Into<String>) -> Error {
        Error::Parse {
            file: self.file.clone(),
            at: Location::Line(line),
            msg: msg.into(),
        }
    }

    fn skip_space(&mut self) {
        let bytes = self.text.as_bytes();
        while self.pos < bytes.len() {
            let c = bytes[self.pos];
            if c == b'\n' {
                self.line += 1;
                self.pos += 1;
            } else if c.is_ascii_whitespace() {
                self.pos += 1;
            } else if Some(c as char) == self.comment {
                while self.pos < bytes.len() && bytes[self.pos] != b'\n' {
                    self.pos += 1;
                }
            } else {
                break;
            }
        }
    }

    /// The next token and its line, or None at end of input.
    pub fn next_token(&mut self) -> Option<(&'a str, usize)> {
        self.skip_space();
        let bytes = self.text.as_bytes();
        if self.pos >= bytes.len() {
            return None;
        }
        let start = self.pos;
        while self.pos < bytes.len()
            && !bytes[self.pos].is_ascii_whitespace()
            && Some(bytes[self.pos] as char) != self.comment
        {
            self.pos += 1;
        }
        Some((&self.text[start..self.pos], self.line))
    }

    pub fn expect_token(&mut self, what: &str) -> Result<(&'a str, usize), Error> {
        self.next_token()
            .ok_or_else(|| self.err(format!("file ended while reading {what}")))
    }

    pub fn expect_usize(&mut self, what: &str) -> Result<usize, Error> {
        let (tok, line) = self.expect_token(what)?;
        tok.parse::<usize>().map_err(|_| {
            self.err_at(
                line,
                format!("expected a non-negative integer for {what}, found `{tok}`"),
            )
        })
    }

    pub fn expect_i64(&mut self, what: &str) -> Result<i64, Error> {
        let (tok, line) = self.expect_token(what)?;
        tok.parse::<i64>().map_err(|_| {
            self.err_at(
                line,
                format!("expected an integer for {what}, found `{tok}`"),
            )
        })
    }

    /// A finite float (NaN and inf are rejected here, where the line is still known).
    pub fn expect_f64(&mut self, what: &str) -> Result<f64, Error> {
        let (tok, line) = self.expect_token(what)?;
        parse_finite(tok).map_err(|m| self.err_at(line, format!("{m} for {what}")))
    }
}

/// Parses a finite f64, accepting Fortran-style `D` exponents that some mesh tools write.
pub fn parse_finite(tok: &str) -> Result<f64, String> {
    let v: f64 = match tok.parse() {
        Ok(v) => v,
        Err(_) => tok
            .replace(['D', 'd'], "e")
            .parse()
            .map_err(|_| format!("expected a number, found `{tok}`"))?,
    };
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("non-finite number `{tok}`"))
    }
}

/// A byte cursor for formats that mix ASCII lines and binary blocks (binary Gmsh).
pub struct Bytes<'a> {
    file: PathBuf,
    data: &'a [u8],
    pos: usize,
    line: usize,
    pub little_endian: bool,
}

impl<'a> Bytes<'a> {
    pub fn new(file: &Path, data: &'a [u8]) -> Self {
        Bytes {
            file: file.to_path_buf(),
            data,
            pos: 0,
            line: 1,
            little_endian: true,
        }
    }

    pub fn pos(&self) -> usize {
        self.pos
    }

    /// An error at the current line (for the ASCII parts).
    pub fn err_line(&self, msg: impl Into<String>) -> Error {
        Error::Parse {
            file: self.file.clone(),
            at: Location::Line(self.line),
            msg: msg.into(),
        }
    }

    /// An error at a byte offset (for the binary parts).
    pub fn err_byte(&self, at: usize, msg: impl Into<String>) -> Error {
        Error::Parse {
            file: self.file.clone(),
            at: Location::Byte(at),
            msg: msg.into(),
        }
    }

    /// The next line without its terminator (\n or \r\n); None at end of data. Non-UTF-8 text is
    /// an error because every ASCII part of these formats is plain ASCII.
    pub fn read_line(&mut self) -> Result<Option<&'a str>, Error> {
        if self.pos >= self.data.len() {
            return Ok(None);
        }
        let start = self.pos;
        let end = self.data[start..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(self.data.len(), |i| start + i);
        self.pos = (end + 1).min(self.data.len());
        let raw = &self.data[start..end];
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        let text = std::str::from_utf8(raw)
            .map_err(|_| self.err_line("expected a text line, found binary data"))?;
        self.line += 1;
        Ok(Some(text))
    }

    /// The next non-empty line, or an error naming what was expected.
    pub fn expect_line(&mut self, what: &str) -> Result<&'a str, Error> {
        loop {
            match self.read_line()? {
                Some(l) if l.trim().is_empty() => continue,
                Some(l) => return Ok(l.trim()),
                None => {
                    return Err(Error::Parse {
                        file: self.file.clone(),
                        at: Location::File,
                        msg: format!("file ended while reading {what}"),
                    });
                }
            }
        }
    }

    /// Skips `\n` and `\r` bytes (the optional newline after binary blocks).
    pub fn skip_newlines(&mut self) {
        while self.pos < self.data.len()
            && (self.data[self.pos] == b'\n' || self.data[self.pos] == b'\r')
        {
            self.pos += 1;
        }
    }

    pub fn starts_with(&self, prefix: &[u8]) -> bool {
        self.data[self.pos..].starts_with(prefix)
    }

    /// Current line number (the line the next read_line returns).
    pub fn line(&self) -> usize {
        self.line
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], Error> {
        if self.pos + n > self.data.len() {
            return Err(self.err_byte(self.pos, format!("file ended inside binary {what}")));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    pub fn read_i32(&mut self, what: &str) -> Result<i32, Error> {
        let b: [u8; 4] = self.take(4, what)?.try_into().expect("4 bytes");
        Ok(if self.little_endian {
            i32::from_le_bytes(b)
        } else {
            i32::from_be_bytes(b)
        })
    }

    pub fn read_f64(&mut self, what: &str) -> Result<f64, Error> {
        let b: [u8; 8] = self.take(8, what)?.try_into().expect("8 bytes");
        Ok(if self.little_endian {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    /// Skips to just after the next line equal to `tag` (for sections we do not read, which may
    /// hold binary data). Line counting stops being meaningful after binary data, so errors past
    /// this point use byte offsets.
    pub fn skip_past(&mut self, tag: &str) -> Result<(), Error> {
        let needle = tag.as_bytes();
        let start = self.pos;
        let mut i = self.pos;
        while i + needle.len() <= self.data.len() {
            // The tag need not start a line: binary blocks end without a newline.
            if &self.data[i..i + needle.len()] == needle
                && self
                    .data
                    .get(i + needle.len())
                    .is_none_or(|&c| c == b'\n' || c == b'\r')
            {
                self.line += self.data[start..i].iter().filter(|&&b| b == b'\n').count();
                self.pos = i;
                self.read_line()?;
                return Ok(());
            }
            i += 1;
        }
        Err(self.err_byte(start, format!("section is never closed by `{tag}`")))
    }
}
