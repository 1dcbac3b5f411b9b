//! Byte-level scanning shared by the readers: lines and whitespace-separated tokens of text
//! without allocating, numbers from tokens, and a bounds-checked cursor over binary data.

/// Lines of a text (split at `\n`, a trailing `\r` removed), numbered from 1.
pub(crate) struct Lines<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Lines<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Self {
            bytes,
            pos: 0,
            line: 0,
        }
    }

    /// Bytes not yet returned.
    pub fn rest(&self) -> &'a [u8] {
        &self.bytes[self.pos..]
    }
}

impl<'a> Iterator for Lines<'a> {
    /// `(line number, content)`.
    type Item = (usize, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let rest = &self.bytes[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n');
        let mut line = &rest[..end.unwrap_or(rest.len())];
        self.pos += end.map_or(rest.len(), |e| e + 1);
        if let [head @ .., b'\r'] = line {
            line = head;
        }
        self.line += 1;
        Some((self.line, line))
    }
}

/// The whitespace-separated tokens of `line`.
pub(crate) fn tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace())
        .filter(|t| !t.is_empty())
}

/// A stream of whitespace-separated tokens over several lines, tracking the line number.
pub(crate) struct Tokens<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Tokens<'a> {
    /// Tokens of `bytes`, whose first byte is on line `first_line`.
    pub fn new(bytes: &'a [u8], first_line: usize) -> Self {
        Self {
            bytes,
            pos: 0,
            line: first_line,
        }
    }

    /// The line of the next token (or of the end of the data).
    pub fn line(&mut self) -> usize {
        self.skip_space();
        self.line
    }

    pub fn remaining_bytes(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn skip_space(&mut self) {
        while let Some(&b) = self.bytes.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            self.line += usize::from(b == b'\n');
            self.pos += 1;
        }
    }
}

impl<'a> Iterator for Tokens<'a> {
    type Item = &'a [u8];

    fn next(&mut self) -> Option<&'a [u8]> {
        self.skip_space();
        let start = self.pos;
        while self
            .bytes
            .get(self.pos)
            .is_some_and(|b| !b.is_ascii_whitespace())
        {
            self.pos += 1;
        }
        (self.pos > start).then(|| &self.bytes[start..self.pos])
    }
}

/// A floating-point number (also `nan`, `inf`; the caller rejects non-finite coordinates).
pub(crate) fn parse_f64(token: &[u8]) -> Option<f64> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

/// A decimal integer with optional sign.
pub(crate) fn parse_i64(token: &[u8]) -> Option<i64> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

/// A token for an error message: at most 24 characters, control characters escaped.
pub(crate) fn show(token: &[u8]) -> String {
    let text = String::from_utf8_lossy(&token[..token.len().min(24)]);
    let ellipsis = if token.len() > 24 { "…" } else { "" };
    format!("{text:?}{ellipsis}")
}

/// Byte order of binary data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Endian {
    Little,
    Big,
}

/// A bounds-checked reader over binary data: every read returns `None` past the end.
pub(crate) struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    pub endian: Endian,
}

impl<'a> Cursor<'a> {
    pub fn new(bytes: &'a [u8], endian: Endian) -> Self {
        Self {
            bytes,
            pos: 0,
            endian,
        }
    }

    pub fn remaining(&self) -> &'a [u8] {
        &self.bytes[self.pos..]
    }

    pub fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let chunk = self.bytes.get(self.pos..self.pos + N)?;
        self.pos += N;
        chunk.try_into().ok()
    }

    pub fn skip(&mut self, n: usize) -> Option<()> {
        let end = self.pos.checked_add(n)?;
        (end <= self.bytes.len()).then(|| self.pos = end)
    }

    pub fn u8(&mut self) -> Option<u8> {
        self.take::<1>().map(|[b]| b)
    }
}

macro_rules! cursor_reads {
    ($($name:ident: $ty:ty),*) => {
        impl Cursor<'_> {
            $(pub fn $name(&mut self) -> Option<$ty> {
                let bytes = self.take()?;
                Some(match self.endian {
                    Endian::Little => <$ty>::from_le_bytes(bytes),
                    Endian::Big => <$ty>::from_be_bytes(bytes),
                })
            })*
        }
    };
}

cursor_reads!(i8: i8, i16: i16, u16: u16, i32: i32, u32: u32, f32: f32, f64: f64);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_strip_carriage_returns_and_count() {
        let lines: Vec<_> = Lines::new(b"a b\r\n\nc").collect();
        assert_eq!(lines, [(1, &b"a b"[..]), (2, &b""[..]), (3, &b"c"[..])]);
    }

    #[test]
    fn tokens_track_lines() {
        let mut t = Tokens::new(b" 1  2\n\n 3\t4 ", 5);
        assert_eq!(t.next(), Some(&b"1"[..]));
        assert_eq!(t.next(), Some(&b"2"[..]));
        assert_eq!(t.line(), 7);
        assert_eq!(t.by_ref().collect::<Vec<_>>(), [&b"3"[..], &b"4"[..]]);
        assert_eq!(t.next(), None);
    }

    #[test]
    fn cursor_reads_both_orders_and_stops_at_the_end() {
        let mut c = Cursor::new(&[1, 0, 0, 1, 7], Endian::Little);
        assert_eq!(c.u16(), Some(1));
        c.endian = Endian::Big;
        assert_eq!(c.u16(), Some(1));
        assert_eq!(c.u16(), None);
        assert_eq!(c.u8(), Some(7));
        assert_eq!(show(b"a\nb"), "\"a\\nb\"");
    }
}
