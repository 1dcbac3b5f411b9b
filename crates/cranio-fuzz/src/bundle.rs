//! Several files packed into one fuzz input: `CRFZB1\n`, then per file its relative path and a
//! newline, a u32 little-endian length and the bytes. Decoding never fails: a path component
//! that is not a plain name becomes `x`, a length beyond the input takes what is left, and
//! bytes that are no bundle at all become one file named `data`.

const MAGIC: &[u8] = b"CRFZB1\n";
/// Files kept from one bundle (the rest is ignored).
const MAX_FILES: usize = 32;

/// The bytes of a bundle of `files` (relative path, content).
pub fn encode(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    for (path, bytes) in files {
        out.extend(path.as_bytes());
        out.push(b'\n');
        out.extend((bytes.len() as u32).to_le_bytes());
        out.extend(bytes);
    }
    out
}

/// The files of bundle `input`, with safe relative paths (see the module doc).
pub fn decode(input: &[u8]) -> Vec<(String, Vec<u8>)> {
    let Some(mut rest) = input.strip_prefix(MAGIC) else {
        return vec![("data".into(), input.to_vec())];
    };
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    while !rest.is_empty() && files.len() < MAX_FILES {
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        let path = safe_path(&rest[..end]);
        rest = rest.get(end + 1..).unwrap_or_default();
        let (length, after) = match rest.split_first_chunk::<4>() {
            Some((length, after)) => (u32::from_le_bytes(*length) as usize, after),
            None => (rest.len(), rest),
        };
        let length = length.min(after.len());
        let bytes = after[..length].to_vec();
        rest = &after[length..];
        if let Some(file) = files.iter_mut().find(|(p, _)| *p == path) {
            file.1 = bytes;
        } else {
            files.push((path, bytes));
        }
    }
    files
}

/// `raw` as a relative path of plain components (at most 4; others become `x`).
fn safe_path(raw: &[u8]) -> String {
    let text = String::from_utf8_lossy(raw);
    let components: Vec<&str> = text
        .split('/')
        .filter(|c| !c.is_empty())
        .take(4)
        .map(|c| {
            let plain = c.len() <= 64
                && c != "."
                && c != ".."
                && c.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b));
            if plain {
                c
            } else {
                "x"
            }
        })
        .collect();
    if components.is_empty() {
        "x".into()
    } else {
        components.join("/")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundles_round_trip_and_hostile_paths_stay_inside() {
        let files = vec![
            ("a/b.txt".to_string(), b"hello".to_vec()),
            ("c".to_string(), Vec::new()),
        ];
        assert_eq!(decode(&encode(&files)), files);
        let hostile = encode(&[
            ("../../etc/passwd".into(), b"x".to_vec()),
            ("/abs/path".into(), b"y".to_vec()),
        ]);
        let decoded = decode(&hostile);
        assert_eq!(decoded[0].0, "x/x/etc/passwd");
        assert_eq!(decoded[1].0, "abs/path");
        let mut truncated = encode(&files);
        truncated.truncate(truncated.len() - 2);
        assert_eq!(decode(&truncated)[0].1, b"hello");
        assert_eq!(decode(b"plain"), vec![("data".into(), b"plain".to_vec())]);
    }
}
