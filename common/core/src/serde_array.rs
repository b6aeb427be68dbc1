//! Serde for `[f64; N]` at any `N`, written as serde writes the array sizes
//! it knows itself (a tuple of `N`), so that a 3-joint value reads and
//! writes exactly as a plain `[f64; 3]` field does. Use it on a field with
//! `#[serde(with = "loop_core::serde_array")]`.

use serde::de::{Error, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserializer, Serializer};

/// Writes `a` as a tuple of `N` numbers.
pub fn serialize<S: Serializer, const N: usize>(a: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
    let mut t = s.serialize_tuple(N)?;
    for x in a {
        t.serialize_element(x)?;
    }
    t.end()
}

/// Reads a tuple of exactly `N` numbers.
pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    d.deserialize_tuple(N, Numbers::<N>)
}

/// The visitor of [`deserialize`].
struct Numbers<const N: usize>;

impl<'de, const N: usize> Visitor<'de> for Numbers<N> {
    type Value = [f64; N];

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "an array of length {N}")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; N], A::Error> {
        let mut out = [0.0; N];
        for (i, o) in out.iter_mut().enumerate() {
            *o = seq
                .next_element()?
                .ok_or_else(|| A::Error::invalid_length(i, &self))?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Plain {
        v: [f64; 3],
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Generic<const N: usize> {
        #[serde(with = "super")]
        v: [f64; N],
    }

    #[test]
    fn three_numbers_read_and_write_as_a_plain_array_does() {
        let plain = Plain {
            v: [1.5, -2.0, 1e-300],
        };
        let generic = Generic { v: plain.v };
        let text = serde_json::to_string(&plain).unwrap();
        assert_eq!(serde_json::to_string(&generic).unwrap(), text);
        assert_eq!(serde_json::from_str::<Generic<3>>(&text).unwrap(), generic);
        let seven = Generic { v: [0.25; 7] };
        let back: Generic<7> =
            serde_json::from_str(&serde_json::to_string(&seven).unwrap()).unwrap();
        assert_eq!(back, seven);
    }

    #[test]
    fn a_wrong_length_is_refused_as_serde_refuses_it() {
        for bad in [r#"{"v":[1.0,2.0]}"#, r#"{"v":[1.0,2.0,3.0,4.0]}"#] {
            let plain = serde_json::from_str::<Plain>(bad).unwrap_err().to_string();
            let generic = serde_json::from_str::<Generic<3>>(bad)
                .unwrap_err()
                .to_string();
            assert_eq!(generic, plain, "{bad}");
        }
    }
}
