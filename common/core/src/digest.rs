//! FNV-1a, 64 bit: the checksum of a checkpoint and the digest of a
//! robot's model. It guards against truncation and corruption; it is no
//! authenticity check.

/// FNV-1a of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}
