//! Canonical hashing of node parameters: a serde `Serializer` that feeds every
//! value, tagged by its shape, into a blake3 hasher. Floats are hashed by their
//! bits; strings and sequences by length and content; struct fields and enum
//! variants by name, so renaming or reordering cannot alias two parameter sets.

use serde::ser::{self, Serialize};

/// Hashes any serialisable value canonically.
pub fn hash_params<T: Serialize + ?Sized>(value: &T, hasher: &mut blake3::Hasher) {
    // Our serializer never fails.
    let _ = value.serialize(&mut HashSer(hasher));
}

pub struct HashSer<'a>(&'a mut blake3::Hasher);

#[derive(Debug)]
pub struct Never;

impl std::fmt::Display for Never {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("hashing error")
    }
}
impl std::error::Error for Never {}
impl ser::Error for Never {
    fn custom<T: std::fmt::Display>(_: T) -> Self {
        Never
    }
}

impl HashSer<'_> {
    fn tag(&mut self, t: u8) {
        self.0.update(&[t]);
    }
    fn bytes(&mut self, b: &[u8]) {
        self.0.update(&(b.len() as u64).to_le_bytes());
        self.0.update(b);
    }
}

macro_rules! int {
    ($name:ident, $t:ty, $tag:expr) => {
        fn $name(self, v: $t) -> Result<(), Never> {
            self.tag($tag);
            self.0.update(&v.to_le_bytes());
            Ok(())
        }
    };
}

impl<'a, 'b> ser::Serializer for &'a mut HashSer<'b> {
    type Ok = ();
    type Error = Never;
    type SerializeSeq = Self;
    type SerializeTuple = Self;
    type SerializeTupleStruct = Self;
    type SerializeTupleVariant = Self;
    type SerializeMap = Self;
    type SerializeStruct = Self;
    type SerializeStructVariant = Self;

    fn serialize_bool(self, v: bool) -> Result<(), Never> {
        self.tag(1);
        self.0.update(&[v as u8]);
        Ok(())
    }
    int!(serialize_i8, i8, 2);
    int!(serialize_i16, i16, 3);
    int!(serialize_i32, i32, 4);
    int!(serialize_i64, i64, 5);
    int!(serialize_u8, u8, 6);
    int!(serialize_u16, u16, 7);
    int!(serialize_u32, u32, 8);
    int!(serialize_u64, u64, 9);
    fn serialize_f32(self, v: f32) -> Result<(), Never> {
        self.tag(10);
        self.0.update(&v.to_bits().to_le_bytes());
        Ok(())
    }
    fn serialize_f64(self, v: f64) -> Result<(), Never> {
        self.tag(11);
        self.0.update(&v.to_bits().to_le_bytes());
        Ok(())
    }
    fn serialize_char(self, v: char) -> Result<(), Never> {
        self.tag(12);
        self.0.update(&(v as u32).to_le_bytes());
        Ok(())
    }
    fn serialize_str(self, v: &str) -> Result<(), Never> {
        self.tag(13);
        self.bytes(v.as_bytes());
        Ok(())
    }
    fn serialize_bytes(self, v: &[u8]) -> Result<(), Never> {
        self.tag(14);
        self.bytes(v);
        Ok(())
    }
    fn serialize_none(self) -> Result<(), Never> {
        self.tag(15);
        Ok(())
    }
    fn serialize_some<T: Serialize + ?Sized>(self, v: &T) -> Result<(), Never> {
        self.tag(16);
        v.serialize(self)
    }
    fn serialize_unit(self) -> Result<(), Never> {
        self.tag(17);
        Ok(())
    }
    fn serialize_unit_struct(self, name: &'static str) -> Result<(), Never> {
        self.tag(18);
        self.bytes(name.as_bytes());
        Ok(())
    }
    fn serialize_unit_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
    ) -> Result<(), Never> {
        self.tag(19);
        self.bytes(variant.as_bytes());
        Ok(())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        name: &'static str,
        v: &T,
    ) -> Result<(), Never> {
        self.tag(20);
        self.bytes(name.as_bytes());
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        v: &T,
    ) -> Result<(), Never> {
        self.tag(21);
        self.bytes(variant.as_bytes());
        v.serialize(self)
    }
    fn serialize_seq(self, len: Option<usize>) -> Result<Self, Never> {
        self.tag(22);
        self.0
            .update(&(len.unwrap_or(usize::MAX) as u64).to_le_bytes());
        Ok(self)
    }
    fn serialize_tuple(self, len: usize) -> Result<Self, Never> {
        self.tag(23);
        self.0.update(&(len as u64).to_le_bytes());
        Ok(self)
    }
    fn serialize_tuple_struct(self, name: &'static str, len: usize) -> Result<Self, Never> {
        self.tag(24);
        self.bytes(name.as_bytes());
        self.0.update(&(len as u64).to_le_bytes());
        Ok(self)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        len: usize,
    ) -> Result<Self, Never> {
        self.tag(25);
        self.bytes(variant.as_bytes());
        self.0.update(&(len as u64).to_le_bytes());
        Ok(self)
    }
    fn serialize_map(self, len: Option<usize>) -> Result<Self, Never> {
        self.tag(26);
        self.0
            .update(&(len.unwrap_or(usize::MAX) as u64).to_le_bytes());
        Ok(self)
    }
    fn serialize_struct(self, name: &'static str, len: usize) -> Result<Self, Never> {
        self.tag(27);
        self.bytes(name.as_bytes());
        self.0.update(&(len as u64).to_le_bytes());
        Ok(self)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        variant: &'static str,
        len: usize,
    ) -> Result<Self, Never> {
        self.tag(28);
        self.bytes(variant.as_bytes());
        self.0.update(&(len as u64).to_le_bytes());
        Ok(self)
    }
}

macro_rules! compound {
    ($tr:ident, $method:ident) => {
        impl ser::$tr for &mut HashSer<'_> {
            type Ok = ();
            type Error = Never;
            fn $method<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), Never> {
                v.serialize(&mut **self)
            }
            fn end(self) -> Result<(), Never> {
                self.tag(29);
                Ok(())
            }
        }
    };
}
compound!(SerializeSeq, serialize_element);
compound!(SerializeTuple, serialize_element);
compound!(SerializeTupleStruct, serialize_field);
compound!(SerializeTupleVariant, serialize_field);

impl ser::SerializeMap for &mut HashSer<'_> {
    type Ok = ();
    type Error = Never;
    fn serialize_key<T: Serialize + ?Sized>(&mut self, k: &T) -> Result<(), Never> {
        k.serialize(&mut **self)
    }
    fn serialize_value<T: Serialize + ?Sized>(&mut self, v: &T) -> Result<(), Never> {
        v.serialize(&mut **self)
    }
    fn end(self) -> Result<(), Never> {
        self.tag(29);
        Ok(())
    }
}

macro_rules! fields {
    ($tr:ident) => {
        impl ser::$tr for &mut HashSer<'_> {
            type Ok = ();
            type Error = Never;
            fn serialize_field<T: Serialize + ?Sized>(
                &mut self,
                key: &'static str,
                v: &T,
            ) -> Result<(), Never> {
                self.bytes(key.as_bytes());
                v.serialize(&mut **self)
            }
            fn end(self) -> Result<(), Never> {
                self.tag(29);
                Ok(())
            }
        }
    };
}
fields!(SerializeStruct);
fields!(SerializeStructVariant);

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Serialize;

    fn h<T: Serialize>(v: &T) -> [u8; 32] {
        let mut hasher = blake3::Hasher::new();
        hash_params(v, &mut hasher);
        *hasher.finalize().as_bytes()
    }

    #[test]
    fn floats_by_bits_and_fields_by_name() {
        #[derive(Serialize)]
        struct A {
            x: f64,
            y: f64,
        }
        #[derive(Serialize)]
        struct B {
            y: f64,
            x: f64,
        }
        assert_eq!(h(&A { x: 1.0, y: 2.0 }), h(&A { x: 1.0, y: 2.0 }));
        assert_ne!(h(&A { x: 0.0, y: 2.0 }), h(&A { x: -0.0, y: 2.0 }));
        assert_ne!(h(&A { x: 1.0, y: 2.0 }), h(&B { y: 1.0, x: 2.0 }));
        assert_ne!(h(&Some(1u32)), h(&1u32));
        assert_ne!(h(&("ab", "c")), h(&("a", "bc")));
    }
}
