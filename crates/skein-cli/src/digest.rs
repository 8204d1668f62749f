//! FNV-1a (64 bits): the identity checks between the files of one run or one sweep — a
//! scenario's text against the summary written from it, a shard's tables against its
//! manifest. It tells a changed or foreign file from the one written; it is not a security
//! measure (anyone can recompute it).

/// FNV-1a (64 bits) of `bytes`, as 16 lower-case hex digits.
pub fn fnv1a64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The published FNV-1a 64 test vectors.
    #[test]
    fn reference_values() {
        assert_eq!(fnv1a64(b""), "cbf29ce484222325");
        assert_eq!(fnv1a64(b"a"), "af63dc4c8601ec8c");
        assert_eq!(fnv1a64(b"foobar"), "85944171f73967e8");
    }
}
