//! Recipes (docs/research/protocols.md 1.4): the ordered fields of a data package, agreed by a setup request
//! and its reply.
//!
//! A setup reply names one type per requested field. `NOT_FOUND` (an unknown name) or `IN_USE`
//! (an input another connection owns) makes the whole recipe invalid; [`Recipe::from_reply`]
//! turns those into [`UrError::NotFound`] and [`UrError::InUse`], naming the fields.

use crate::error::{CodecError, UrError};
use crate::types::{RtdeType, Value};

/// A setup reply's type string for an unknown field.
pub const NOT_FOUND: &str = "NOT_FOUND";
/// A setup reply's type string for an input another connection owns.
pub const IN_USE: &str = "IN_USE";

/// The fields of one recipe, in wire order.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    /// The recipe id (input recipes: per connection, from 1; outputs: 1).
    pub id: u8,
    /// `(name, type)` in order.
    pub fields: Vec<(String, RtdeType)>,
}

impl Recipe {
    /// The recipe a setup reply agrees to.
    pub fn from_reply(id: u8, names: &[String], types: &[String]) -> Result<Recipe, UrError> {
        if names.len() != types.len() {
            return Err(UrError::Protocol(format!(
                "setup reply has {} types for {} fields",
                types.len(),
                names.len()
            )));
        }
        let pick = |t: &str| -> Vec<String> {
            names
                .iter()
                .zip(types)
                .filter(|(_, ty)| *ty == t)
                .map(|(n, _)| n.clone())
                .collect()
        };
        let not_found = pick(NOT_FOUND);
        if !not_found.is_empty() {
            return Err(UrError::NotFound(not_found));
        }
        let in_use = pick(IN_USE);
        if !in_use.is_empty() {
            return Err(UrError::InUse(in_use));
        }
        let mut fields = Vec::with_capacity(names.len());
        for (n, t) in names.iter().zip(types) {
            let ty = RtdeType::from_name(t).ok_or_else(|| {
                UrError::Protocol(format!("unknown type {t:?} for field {n:?} in setup reply"))
            })?;
            fields.push((n.clone(), ty));
        }
        Ok(Recipe { id, fields })
    }

    /// Bytes of one data package's fields.
    pub fn payload_len(&self) -> usize {
        self.fields.iter().map(|(_, t)| t.size()).sum()
    }

    /// Position of field `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.fields.iter().position(|(n, _)| n == name)
    }

    /// Packs `values` (one per field, of the field's type).
    pub fn encode(&self, values: &[Value]) -> Result<Vec<u8>, CodecError> {
        if values.len() != self.fields.len() {
            return Err(CodecError::Recipe(format!(
                "recipe {} has {} fields, got {} values",
                self.id,
                self.fields.len(),
                values.len()
            )));
        }
        let mut out = Vec::with_capacity(self.payload_len());
        for ((name, ty), v) in self.fields.iter().zip(values) {
            if v.rtde_type() != *ty {
                return Err(CodecError::Recipe(format!(
                    "field {name} is {}, got {}",
                    ty.name(),
                    v.rtde_type().name()
                )));
            }
            v.encode(&mut out);
        }
        Ok(out)
    }

    /// Unpacks a data package's fields; the payload must be exactly as long as the recipe.
    pub fn decode(&self, payload: &[u8]) -> Result<Vec<Value>, CodecError> {
        if payload.len() != self.payload_len() {
            return Err(CodecError::Recipe(format!(
                "recipe {} needs {} bytes, the package has {}",
                self.id,
                self.payload_len(),
                payload.len()
            )));
        }
        let mut rest = payload;
        let mut out = Vec::with_capacity(self.fields.len());
        for (_, ty) in &self.fields {
            let (v, r) = Value::decode(*ty, rest)?;
            out.push(v);
            rest = r;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn not_found_and_in_use_name_the_fields() {
        let err = Recipe::from_reply(
            1,
            &names(&["timestamp", "bogus"]),
            &names(&["DOUBLE", "NOT_FOUND"]),
        )
        .unwrap_err();
        assert!(matches!(err, UrError::NotFound(f) if f == ["bogus"]));
        let err = Recipe::from_reply(0, &names(&["input_int_register_0"]), &names(&["IN_USE"]))
            .unwrap_err();
        assert!(matches!(err, UrError::InUse(f) if f == ["input_int_register_0"]));
    }

    #[test]
    fn move_l_recipe_packs_as_captured() {
        // Recipe 1 of ur_rtde: i0 d0..d7 i1.
        let mut n = vec!["input_int_register_0".to_string()];
        n.extend((0..8).map(|k| format!("input_double_register_{k}")));
        n.push("input_int_register_1".into());
        let mut t = vec!["INT32".to_string()];
        t.extend((0..8).map(|_| "DOUBLE".to_string()));
        t.push("INT32".into());
        let r = Recipe::from_reply(1, &n, &t).unwrap();
        assert_eq!(r.payload_len(), 72);
        let mut v = vec![Value::Int32(3)];
        v.extend((0..8).map(|k| Value::Double(k as f64)));
        v.push(Value::Int32(0));
        let bytes = r.encode(&v).unwrap();
        assert_eq!(&bytes[..4], &[0, 0, 0, 3]);
        assert_eq!(r.decode(&bytes).unwrap(), v);
        assert!(r.decode(&bytes[1..]).is_err());
        let mut wrong = v.clone();
        wrong[0] = Value::Double(3.0);
        assert!(r.encode(&wrong).is_err());
    }
}
