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

/// Serde for `Vec<[f64; N]>` (one row of `N` per tick), written as a
/// plain `Vec<[f64; 3]>` is at `N = 3`: `#[serde(with = "loop_core::serde_array::rows")]`.
pub mod rows {
    use serde::de::{SeqAccess, Visitor};
    use serde::ser::SerializeSeq;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// One row, through the array functions of the parent module.
    #[derive(Serialize, Deserialize)]
    #[serde(transparent)]
    struct Row<const N: usize>(#[serde(with = "super")] [f64; N]);

    /// Writes every row as a sequence.
    pub fn serialize<S: Serializer, const N: usize>(
        rows: &[[f64; N]],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(rows.len()))?;
        for r in rows {
            seq.serialize_element(&Row(*r))?;
        }
        seq.end()
    }

    /// Reads a sequence of rows of exactly `N` numbers each.
    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
        d: D,
    ) -> Result<Vec<[f64; N]>, D::Error> {
        d.deserialize_seq(Rows::<N>)
    }

    struct Rows<const N: usize>;

    impl<'de, const N: usize> Visitor<'de> for Rows<N> {
        type Value = Vec<[f64; N]>;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            write!(f, "a sequence of arrays of length {N}")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0));
            while let Some(Row(r)) = seq.next_element::<Row<N>>()? {
                out.push(r);
            }
            Ok(out)
        }
    }

    /// `Option<Vec<[f64; N]>>`, written as a plain `Option<Vec<[f64; 3]>>` is.
    pub mod optional {
        use serde::{Deserialize, Deserializer, Serialize, Serializer};

        #[derive(Deserialize)]
        #[serde(transparent)]
        struct Rows<const N: usize>(#[serde(with = "super")] Vec<[f64; N]>);

        /// The rows, borrowed, to be written.
        struct RowsRef<'a, const N: usize>(&'a [[f64; N]]);

        impl<const N: usize> Serialize for RowsRef<'_, N> {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                super::serialize(self.0, s)
            }
        }

        /// Writes `None` or the rows.
        pub fn serialize<S: Serializer, const N: usize>(
            rows: &Option<Vec<[f64; N]>>,
            s: S,
        ) -> Result<S::Ok, S::Error> {
            match rows {
                Some(r) => s.serialize_some(&RowsRef(r)),
                None => s.serialize_none(),
            }
        }

        /// Reads `None` or the rows.
        pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(
            d: D,
        ) -> Result<Option<Vec<[f64; N]>>, D::Error> {
            Ok(Option::<Rows<N>>::deserialize(d)?.map(|r| r.0))
        }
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

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct PlainRows {
        rows: Vec<[f64; 3]>,
        best: Option<Vec<[f64; 3]>>,
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct GenericRows<const N: usize> {
        #[serde(with = "super::rows")]
        rows: Vec<[f64; N]>,
        #[serde(with = "super::rows::optional")]
        best: Option<Vec<[f64; N]>>,
    }

    #[test]
    fn rows_read_and_write_as_plain_rows_do_and_refuse_another_length() {
        let plain = PlainRows {
            rows: vec![[1.0, -2.5, 3e-9], [0.0; 3]],
            best: Some(vec![[4.0; 3]]),
        };
        let text = serde_json::to_string(&plain).unwrap();
        let generic: GenericRows<3> = serde_json::from_str(&text).unwrap();
        assert_eq!(generic.rows, plain.rows);
        assert_eq!(serde_json::to_string(&generic).unwrap(), text);
        let none = r#"{"rows":[],"best":null}"#;
        assert_eq!(
            serde_json::from_str::<GenericRows<3>>(none).unwrap().best,
            None
        );
        let err = serde_json::from_str::<GenericRows<4>>(&text).unwrap_err();
        assert!(err.to_string().contains("length 4"), "{err}");
    }
}
