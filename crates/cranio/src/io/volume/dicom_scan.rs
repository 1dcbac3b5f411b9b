//! A bounded pre-scan of a DICOM file's element headers, run before the dicom crate parses it,
//! so that hostile files are refused before they can exhaust the stack or the memory:
//! - sequences nested deeper than [`MAX_NESTING`] (the crate parses them recursively);
//! - a defined element length beyond the bytes left in the file or in its enclosing item or
//!   sequence (the crate allocates what a length declares).
//!
//! The scan walks the file meta group (explicit VR little endian) and the data set in the
//! transfer syntax the meta group names: implicit VR little endian, explicit VR big endian, and
//! explicit VR little endian for every other syntax (the encapsulated ones included: their
//! pixel data fragments are skipped by length). A deflated data set is inflated first, at most
//! [`MAX_INFLATED`] bytes of it (a larger one is refused: the scan holds it in memory), and
//! its elements scanned as explicit VR little endian. A file without the `DICM` magic is not
//! scanned: the crate refuses it itself. Element values are never read, only skipped.

use dicom_core::dictionary::{DataDictionary, DataDictionaryEntry, VirtualVr};
use dicom_core::{Tag, VR};
use dicom_dictionary_std::StandardDataDictionary;

/// The deepest nesting of sequences accepted.
pub const MAX_NESTING: usize = 64;

/// The largest inflated data set of a deflated file accepted (bytes): far above a CT slice (a
/// deflated multi-frame volume beyond it is refused), and what bounds the memory of a bomb.
pub const MAX_INFLATED: u64 = 64 << 20;

const IMPLICIT_VR_LITTLE_ENDIAN: &str = "1.2.840.10008.1.2";
const EXPLICIT_VR_BIG_ENDIAN: &str = "1.2.840.10008.1.2.2";
const DEFLATED_EXPLICIT_VR_LITTLE_ENDIAN: &str = "1.2.840.10008.1.2.1.99";
const UNDEFINED_LENGTH: u32 = 0xFFFF_FFFF;
const ITEM: Tag = Tag(0xFFFE, 0xE000);
const ITEM_DELIMITER: Tag = Tag(0xFFFE, 0xE00D);
const SEQUENCE_DELIMITER: Tag = Tag(0xFFFE, 0xE0DD);
const PIXEL_DATA: Tag = Tag(0x7FE0, 0x0010);
const TRANSFER_SYNTAX_UID: Tag = Tag(0x0002, 0x0010);

/// How the data set encodes element headers.
#[derive(Clone, Copy, PartialEq, Eq)]
struct Encoding {
    is_explicit: bool,
    is_big_endian: bool,
}

/// An open container: a sequence (holding items), an item (holding elements) or encapsulated
/// pixel data (holding fragments); `end` is `None` for an undefined length.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Container {
    Sequence { end: Option<usize> },
    Item { end: Option<usize> },
    Fragments,
}

impl Container {
    fn end(self) -> Option<usize> {
        match self {
            Self::Sequence { end } | Self::Item { end } => end,
            Self::Fragments => None,
        }
    }
}

/// Checks the element headers of a whole DICOM file's bytes.
///
/// # Errors
/// The cause, for sequences nested deeper than [`MAX_NESTING`] or a length beyond what is left.
pub fn prescan(bytes: &[u8]) -> Result<(), String> {
    let start = if bytes.get(128..132) == Some(b"DICM") {
        132
    } else if bytes.starts_with(b"DICM") {
        4
    } else {
        return Ok(());
    };
    let meta = Encoding {
        is_explicit: true,
        is_big_endian: false,
    };
    let mut scanner = Scanner {
        bytes,
        pos: start,
        encoding: meta,
        stack: Vec::new(),
    };
    let mut transfer_syntax = String::new();
    while let Some(header) = scanner.peek_header() {
        if header.tag.0 != 0x0002 {
            break;
        }
        scanner.pos = header.value_start;
        let value = scanner.skip_value(header)?;
        if header.tag == TRANSFER_SYNTAX_UID {
            transfer_syntax = String::from_utf8_lossy(value)
                .trim_end_matches(['\0', ' '])
                .to_owned();
        }
    }
    scanner.encoding = match transfer_syntax.as_str() {
        DEFLATED_EXPLICIT_VR_LITTLE_ENDIAN => {
            let inflated = inflate(&bytes[scanner.pos.min(bytes.len())..])?;
            let mut inner = Scanner {
                bytes: &inflated,
                pos: 0,
                encoding: meta,
                stack: Vec::new(),
            };
            return inner.data_set();
        }
        IMPLICIT_VR_LITTLE_ENDIAN => Encoding {
            is_explicit: false,
            is_big_endian: false,
        },
        EXPLICIT_VR_BIG_ENDIAN => Encoding {
            is_explicit: true,
            is_big_endian: true,
        },
        _ => meta,
    };
    scanner.data_set()
}

/// The raw deflate stream `compressed` inflated, refused beyond [`MAX_INFLATED`] bytes.
fn inflate(compressed: &[u8]) -> Result<Vec<u8>, String> {
    use std::io::Read;
    // Reserved whole (pages are touched only as written): growing by doubling would copy.
    let mut inflated = Vec::with_capacity(MAX_INFLATED as usize + 1);
    flate2::read::DeflateDecoder::new(compressed)
        .take(MAX_INFLATED + 1)
        .read_to_end(&mut inflated)
        .map_err(|e| format!("the deflated data set does not inflate: {e}"))?;
    if inflated.len() as u64 > MAX_INFLATED {
        return Err(format!(
            "the deflated data set inflates beyond {} MiB",
            MAX_INFLATED >> 20
        ));
    }
    Ok(inflated)
}

/// One element header.
#[derive(Clone, Copy)]
struct Header {
    tag: Tag,
    /// `None` for items and delimiters, and implicit VR elements the dictionary does not know.
    vr: Option<VR>,
    length: u32,
    /// Where the header starts and its value starts.
    offset: usize,
    value_start: usize,
}

struct Scanner<'a> {
    bytes: &'a [u8],
    pos: usize,
    encoding: Encoding,
    stack: Vec<Container>,
}

impl<'a> Scanner<'a> {
    fn u16_at(&self, at: usize) -> Option<u16> {
        let b = self.bytes.get(at..at + 2)?.try_into().ok()?;
        Some(self.order(u16::from_be_bytes, u16::from_le_bytes, b))
    }

    fn u32_at(&self, at: usize) -> Option<u32> {
        let b = self.bytes.get(at..at + 4)?.try_into().ok()?;
        Some(self.order(u32::from_be_bytes, u32::from_le_bytes, b))
    }

    /// `bytes` decoded in the data set's byte order.
    fn order<B, T>(&self, big: fn(B) -> T, little: fn(B) -> T, bytes: B) -> T {
        if self.encoding.is_big_endian {
            big(bytes)
        } else {
            little(bytes)
        }
    }

    /// The header at the current position; `None` at the end of the data (a header cut short
    /// is left for the parser to report).
    fn peek_header(&self) -> Option<Header> {
        let at = self.pos;
        let (Some(group), Some(element)) = (self.u16_at(at), self.u16_at(at + 2)) else {
            return None;
        };
        let tag = Tag(group, element);
        let header = |vr, length: Option<u32>, value_start| {
            length.map(|length| Header {
                tag,
                vr,
                length,
                offset: at,
                value_start,
            })
        };
        if group == 0xFFFE {
            return header(None, self.u32_at(at + 4), at + 8);
        }
        if !self.encoding.is_explicit {
            let vr = match StandardDataDictionary.by_tag(tag).map(|e| e.vr()) {
                Some(VirtualVr::Exact(vr)) => Some(vr),
                _ => None,
            };
            return header(vr, self.u32_at(at + 4), at + 8);
        }
        let code = self.bytes.get(at + 4..at + 6)?;
        // As the parser does: an unknown VR is read as UN.
        let vr = VR::from_binary([code[0], code[1]]).unwrap_or(VR::UN);
        let has_long_length = matches!(
            vr,
            VR::OB
                | VR::OD
                | VR::OF
                | VR::OL
                | VR::OV
                | VR::OW
                | VR::SQ
                | VR::SV
                | VR::UC
                | VR::UN
                | VR::UR
                | VR::UT
                | VR::UV
        );
        if has_long_length {
            header(Some(vr), self.u32_at(at + 8), at + 12)
        } else {
            header(Some(vr), self.u16_at(at + 6).map(u32::from), at + 8)
        }
    }

    /// Where the innermost container with a defined length ends (else the end of the file).
    fn limit(&self) -> usize {
        self.stack
            .iter()
            .rev()
            .find_map(|c| c.end())
            .unwrap_or(self.bytes.len())
    }

    /// Skips the defined-length value of `header` (the position is at its start) and returns it.
    fn skip_value(&mut self, header: Header) -> Result<&'a [u8], String> {
        let end = self.defined_end(header)?;
        let value = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(value)
    }

    /// The end of the defined-length value of `header`, checked against [`Scanner::limit`].
    fn defined_end(&self, header: Header) -> Result<usize, String> {
        let limit = self.limit();
        let remaining = limit.saturating_sub(header.value_start);
        if header.length == UNDEFINED_LENGTH || header.length as usize > remaining {
            let length = if header.length == UNDEFINED_LENGTH {
                "an undefined length".to_owned()
            } else {
                format!("a length of {} bytes", header.length)
            };
            return Err(format!(
                "element {} at byte {} declares {length}, but {remaining} bytes remain",
                header.tag, header.offset
            ));
        }
        Ok(header.value_start + header.length as usize)
    }

    fn push(&mut self, container: Container, offset: usize) -> Result<(), String> {
        self.stack.push(container);
        // Each level of nesting is a sequence and its item; pixel data fragments add one.
        if self.stack.len() > 2 * MAX_NESTING + 1 {
            return Err(format!(
                "sequences nested deeper than {MAX_NESTING} at byte {offset}"
            ));
        }
        Ok(())
    }

    /// Walks the data set to its end.
    fn data_set(&mut self) -> Result<(), String> {
        loop {
            // Close the containers whose defined length ends here.
            while let Some(end) = self.stack.last().and_then(|c| c.end()) {
                if self.pos < end {
                    break;
                }
                self.stack.pop();
            }
            let Some(header) = self.peek_header() else {
                return Ok(());
            };
            self.pos = header.value_start;
            self.element(header)?;
        }
    }

    /// Steps over one header: opens a container, closes one, or skips a value.
    fn element(&mut self, header: Header) -> Result<(), String> {
        let top = self.stack.last().copied();
        match header.tag {
            ITEM if top == Some(Container::Fragments) => {
                self.skip_value(header)?;
            }
            ITEM => {
                let end = self.container_end(header)?;
                self.push(Container::Item { end }, header.offset)?;
            }
            ITEM_DELIMITER => {
                if matches!(top, Some(Container::Item { end: None })) {
                    self.stack.pop();
                }
            }
            SEQUENCE_DELIMITER => {
                if matches!(
                    top,
                    Some(Container::Sequence { end: None } | Container::Fragments)
                ) {
                    self.stack.pop();
                }
            }
            PIXEL_DATA if header.length == UNDEFINED_LENGTH && header.vr != Some(VR::SQ) => {
                self.push(Container::Fragments, header.offset)?;
            }
            _ if header.vr == Some(VR::SQ) || header.length == UNDEFINED_LENGTH => {
                let end = self.container_end(header)?;
                self.push(Container::Sequence { end }, header.offset)?;
            }
            _ => {
                self.skip_value(header)?;
            }
        }
        Ok(())
    }

    /// The end of a container's value: `None` for an undefined length, else checked.
    fn container_end(&self, header: Header) -> Result<Option<usize>, String> {
        if header.length == UNDEFINED_LENGTH {
            Ok(None)
        } else {
            self.defined_end(header).map(Some)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cranio_testkit::hostile_dicom::{
        declared_length, defined_nested_sequences, deflate, deflated_data_set, nested_sequences,
    };

    #[test]
    fn a_deflated_data_set_is_scanned_after_inflating() {
        assert_eq!(prescan(&deflate(&nested_sequences(MAX_NESTING))), Ok(()));
        assert_eq!(prescan(&deflate(&defined_nested_sequences(10))), Ok(()));
        let error = prescan(&deflate(&nested_sequences(3000))).unwrap_err();
        assert!(
            error.starts_with("sequences nested deeper than 64 at byte "),
            "{error}"
        );
        let error = prescan(&deflate(&declared_length(0xFFFF_FFF0, 1024))).unwrap_err();
        assert!(
            error.contains("declares a length of 4294967280 bytes"),
            "{error}"
        );
    }

    #[test]
    fn a_deflate_bomb_is_refused_at_the_cap() {
        let mut zeros = std::io::Read::take(std::io::repeat(0), MAX_INFLATED + 1);
        let bomb = deflated_data_set(&mut zeros);
        assert!(bomb.len() < 1 << 20, "{} bytes", bomb.len());
        assert_eq!(
            prescan(&bomb),
            Err("the deflated data set inflates beyond 64 MiB".to_owned())
        );
        // A reserved deflate block type right after the meta group.
        let mut garbage = deflate(&nested_sequences(1));
        let meta_end = 144 + u32::from_le_bytes(garbage[140..144].try_into().unwrap()) as usize;
        garbage[meta_end..].fill(0xFF);
        let error = prescan(&garbage).unwrap_err();
        assert!(
            error.starts_with("the deflated data set does not inflate: "),
            "{error}"
        );
    }

    #[test]
    fn valid_nesting_and_lengths_pass() {
        assert_eq!(prescan(&nested_sequences(MAX_NESTING)), Ok(()));
        assert_eq!(prescan(&defined_nested_sequences(MAX_NESTING)), Ok(()));
        assert_eq!(prescan(&declared_length(16, 1024)), Ok(()));
    }

    #[test]
    fn deep_nesting_is_refused() {
        for bytes in [nested_sequences(3000), defined_nested_sequences(3000)] {
            let error = prescan(&bytes).unwrap_err();
            assert!(
                error.starts_with("sequences nested deeper than 64 at byte "),
                "{error}"
            );
        }
    }

    #[test]
    fn a_length_beyond_the_file_is_refused() {
        let error = prescan(&declared_length(0xFFFF_FFF0, 1024)).unwrap_err();
        assert_eq!(
            error,
            "element (7FE0,0010) at byte 262 declares a length of 4294967280 bytes, but 750 \
             bytes remain"
        );
    }
}
