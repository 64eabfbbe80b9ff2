//! A learner's variables by name: what a checkpoint holds, what the two
//! engines exchange (the candle engine is built from, and checked against,
//! the fast engine's variables), and what is checked finite before a policy
//! leaves the learner. Below both engines and the checkpoint: it imports
//! neither.
//!
//! Names: a network `NET` (`pi`, `qf1`, `qf2`, `vf`) is `NET` (its flat
//! parameters), `NET.adam.m`, `NET.adam.v` (Adam's moments) and
//! `NET.adam.t` (its step count); targets are `qf1_target`, `qf2_target`,
//! `vf_target`; SAC v2's temperature is `log_alpha` with its own Adam
//! state; TAC's entropic index is `q`.
use std::collections::BTreeMap;


/// A variable of the learner that a checkpoint restores.
#[derive(Debug, Clone, PartialEq)]
pub enum Variable {
    Tensor(Vec<f32>),
    Scalar(f64),
}

/// A learner's variables by name.
pub type Variables = BTreeMap<String, Variable>;

/// Errors restoring variables.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("checkpoint lacks variable {0:?}")]
    Missing(String),
    #[error("variable {name:?} has {got} values, the learner has {expected}")]
    Size { name: String, got: usize, expected: usize },
    #[error("the candle engine could not take the variables: {0}")]
    Engine(String),
}

/// The first variable holding a NaN or an infinity, if any.
pub fn first_non_finite(vars: &Variables) -> Option<String> {
    vars.iter()
        .find(|(_, v)| match v {
            Variable::Tensor(t) => !t.iter().all(|x| x.is_finite()),
            Variable::Scalar(s) => !s.is_finite(),
        })
        .map(|(k, _)| k.clone())
}

/// Copies tensor `name` into `into`, which must have its size.
pub fn take_tensor(vars: &Variables, name: &str, into: &mut Vec<f32>) -> Result<(), StateError> {
    match vars.get(name) {
        Some(Variable::Tensor(t)) if t.len() == into.len() => {
            into.clone_from(t);
            Ok(())
        }
        Some(Variable::Tensor(t)) => Err(StateError::Size { name: name.into(), got: t.len(), expected: into.len() }),
        _ => Err(StateError::Missing(name.into())),
    }
}

/// Scalar `name`.
pub fn take_scalar(vars: &Variables, name: &str) -> Result<f64, StateError> {
    match vars.get(name) {
        Some(Variable::Scalar(s)) => Ok(*s),
        _ => Err(StateError::Missing(name.into())),
    }
}


/// Checks that `vars` has every variable of `want` with its kind and size
/// (an engine whose own layout is `want`).
pub fn check_layout(vars: &Variables, want: &Variables) -> Result<(), StateError> {
    for (name, w) in want {
        match (vars.get(name), w) {
            (Some(Variable::Tensor(t)), Variable::Tensor(w)) if t.len() != w.len() => {
                return Err(StateError::Size { name: name.clone(), got: t.len(), expected: w.len() })
            }
            (Some(Variable::Tensor(_)), Variable::Tensor(_)) | (Some(Variable::Scalar(_)), Variable::Scalar(_)) => {}
            _ => return Err(StateError::Missing(name.clone())),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nan_or_inf_is_found_by_name() {
        let mut v = Variables::new();
        v.insert("a".into(), Variable::Tensor(vec![1.0, 2.0]));
        v.insert("b".into(), Variable::Scalar(0.5));
        assert_eq!(first_non_finite(&v), None);
        v.insert("c".into(), Variable::Tensor(vec![1.0, f32::NAN]));
        assert_eq!(first_non_finite(&v).as_deref(), Some("c"));
        v.insert("c".into(), Variable::Scalar(f64::INFINITY));
        assert_eq!(first_non_finite(&v).as_deref(), Some("c"));
    }

    #[test]
    fn a_wrong_size_or_kind_is_refused_and_leaves_the_target_alone() {
        let mut v = Variables::new();
        v.insert("t".into(), Variable::Tensor(vec![1.0, 2.0, 3.0]));
        v.insert("s".into(), Variable::Scalar(2.0));
        let mut into = vec![0.0; 2];
        assert!(matches!(take_tensor(&v, "t", &mut into), Err(StateError::Size { got: 3, expected: 2, .. })));
        assert_eq!(into, vec![0.0; 2]);
        assert!(matches!(take_tensor(&v, "s", &mut into), Err(StateError::Missing(_))));
        assert!(matches!(take_scalar(&v, "t"), Err(StateError::Missing(_))));
        assert_eq!(take_scalar(&v, "s").unwrap(), 2.0);
        let mut want = Variables::new();
        want.insert("t".into(), Variable::Tensor(vec![0.0; 3]));
        want.insert("s".into(), Variable::Scalar(0.0));
        check_layout(&v, &want).unwrap();
        want.insert("t".into(), Variable::Tensor(vec![0.0; 4]));
        assert!(matches!(check_layout(&v, &want), Err(StateError::Size { got: 3, expected: 4, .. })));
        want.insert("t".into(), Variable::Scalar(0.0));
        assert!(matches!(check_layout(&v, &want), Err(StateError::Missing(_))));
    }
}
