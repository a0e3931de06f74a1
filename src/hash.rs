//! FNV-1a, 64 bits: the crate's one fingerprint, shared by the engine (sweep files, kept
//! study results) and the learner (checkpoints). It tells files and configurations apart;
//! it is not a signature against deliberate forgery.

const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const PRIME: u64 = 0x0000_0100_0000_01b3;

/// FNV-1a 64 over `parts` in order, as if they were one byte string.
pub fn fnv1a(parts: &[&[u8]]) -> u64 {
    parts.iter().fold(OFFSET, |h, part| {
        part.iter()
            .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(PRIME))
    })
}

/// [`fnv1a`] as 16 lower-case hex digits.
pub fn fnv1a_hex(parts: &[&[u8]]) -> String {
    format!("{:016x}", fnv1a(parts))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_published_test_vectors() {
        // From the FNV reference test suite (Fowler, Noll, Vo): "", "a", "foobar".
        assert_eq!(fnv1a(&[]), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(&[b"a"]), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(&[b"foobar"]), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn parts_hash_as_their_concatenation() {
        assert_eq!(fnv1a(&[b"foo", b"", b"bar"]), fnv1a(&[b"foobar"]));
        assert_eq!(fnv1a_hex(&[b"foobar"]), "85944171f73967e8");
    }
}
