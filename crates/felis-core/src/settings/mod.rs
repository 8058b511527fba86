//! The learners' settings: one table of every setting (its paper symbol, meaning, kind, valid
//! range, and each algorithm's default), from which reading, writing, checking, the bindings,
//! the configuration schema, the command line and the checkpoints all take them.
use crate::error::{Error, Result};
use std::fmt;

mod table;

pub use table::TABLE;

/// Whether a setting is a count or a real number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Whole,
    Real,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Whole => "whole",
            Kind::Real => "real",
        }
    }
}

/// The values a setting may take: finite, from `min` to `max`, each end open or closed, as
/// `rule` says in words.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    pub min: f64,
    pub min_open: bool,
    pub max: f64,
    pub max_open: bool,
    /// what the error message says the value must be
    pub rule: &'static str,
}

impl Range {
    pub fn contains(&self, v: f64) -> bool {
        let above = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        let below = if self.max_open {
            v < self.max
        } else {
            v <= self.max
        };
        v.is_finite() && above && below
    }
}

/// `v` as a person types it: whole numbers without a fraction, others in Rust's shortest
/// round-trip form (`1e300`, not its 301 digits).
fn shortest(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v:?}")
    }
}

/// One setting: a row of [`TABLE`].
#[derive(Debug)]
pub struct Setting {
    pub name: &'static str,
    /// the paper's symbol
    pub symbol: &'static str,
    /// what it is, in one line
    pub doc: &'static str,
    pub kind: Kind,
    pub range: Range,
    /// `(algorithm, default)` for each algorithm that has this setting
    pub defaults: &'static [(&'static str, f64)],
    /// why an algorithm without this setting has none (empty: no reason to give)
    pub absent: &'static str,
}

impl Setting {
    /// The default of `algorithm`, if it has this setting.
    pub fn default_of(&self, algorithm: &str) -> Option<f64> {
        self.defaults
            .iter()
            .find(|(a, _)| *a == algorithm)
            .map(|&(_, v)| v)
    }

    /// Checks `value` against the kind and the range.
    pub fn check(&self, value: f64) -> Result<f64> {
        let of_its_kind = self.kind == Kind::Real || value.fract() == 0.0;
        if of_its_kind && self.range.contains(value) {
            Ok(value)
        } else {
            Err(Error::Setting(format!(
                "{} must be {} (got {})",
                self.name,
                self.range.rule,
                shortest(value)
            )))
        }
    }
}
/// The row of the setting called `name`.
pub fn setting(name: &str) -> Option<&'static Setting> {
    TABLE.iter().find(|s| s.name == name)
}

/// The rows of [`TABLE`] with a default for the algorithm called `algorithm`, in the table's
/// order.
pub(crate) fn rows_of(algorithm: &'static str) -> impl Iterator<Item = &'static Setting> + Clone {
    TABLE
        .iter()
        .filter(move |s| s.default_of(algorithm).is_some())
}

/// The settings of one algorithm: a value for each row of [`TABLE`] that has a default for it.
/// [`Settings::paper`] and [`Settings::algorithm`] are the registry's
/// ([`crate::algorithms`]): the table names its algorithms, and imports none of them.
#[derive(Clone, PartialEq)]
pub struct Settings {
    /// the name of its algorithm, a row of [`crate::algorithms::REGISTRY`]
    algorithm: &'static str,
    /// in the order of `rows_of(algorithm)`
    values: Vec<f64>,
}

impl Settings {
    /// The paper's settings for the algorithm called `algorithm`, a name in the registry.
    pub(crate) fn paper_of(algorithm: &'static str) -> Settings {
        let values = rows_of(algorithm)
            .map(|s| s.default_of(algorithm).expect("a setting of it"))
            .collect();
        Settings { algorithm, values }
    }

    /// The name of its algorithm.
    pub(crate) fn algorithm_name(&self) -> &'static str {
        self.algorithm
    }

    /// `(setting, value)` of each of the algorithm's settings, in the table's order.
    pub fn iter(&self) -> impl Iterator<Item = (&'static Setting, f64)> + '_ {
        rows_of(self.algorithm).zip(self.values.iter().copied())
    }

    fn index(&self, name: &str) -> Option<usize> {
        rows_of(self.algorithm).position(|s| s.name == name)
    }

    /// The value of `name`, if it is a setting of this algorithm.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.index(name).map(|i| self.values[i])
    }

    /// The value of a setting this algorithm has; for the learners, whose settings the table
    /// guarantees (a name it lacks is a bug, found by the learner's first test).
    pub fn value(&self, name: &str) -> f64 {
        self.get(name).unwrap_or_else(|| {
            panic!(
                "{name} is not a setting of {}: add it to the table",
                self.algorithm
            )
        })
    }

    /// A whole setting as a count.
    pub fn count(&self, name: &str) -> usize {
        self.value(name) as usize
    }

    /// Sets one setting, refusing names the algorithm does not have and values out of range.
    pub fn set(&mut self, name: &str, value: f64) -> Result<()> {
        let algorithm = self.algorithm;
        let Some(i) = self.index(name) else {
            // Why the algorithm lacks it where the table says; else what it has instead.
            let hint = match setting(name) {
                Some(s) if !s.absent.is_empty() => s.absent.to_string(),
                _ => {
                    let keys: Vec<&str> = rows_of(algorithm).map(|s| s.name).collect();
                    format!("; its settings are: {}", keys.join(", "))
                }
            };
            return Err(Error::Setting(format!(
                "'{name}' is not a setting of {algorithm}{hint}"
            )));
        };
        let row = rows_of(algorithm).nth(i).expect("found above");
        self.values[i] = row.check(value)?;
        Ok(())
    }

    /// Checks every value (a value `set` refused cannot be here; this guards the others).
    pub fn validate(&self) -> Result<()> {
        for (row, v) in self.iter() {
            row.check(v)?;
        }
        Ok(())
    }
}

/// As when it held the registry's handle: `Settings { algorithm: Algorithm("bac"), values: [..] }`.
impl fmt::Debug for Settings {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Settings")
            .field(
                "algorithm",
                &format_args!("Algorithm({:?})", self.algorithm),
            )
            .field("values", &self.values)
            .finish()
    }
}

#[cfg(test)]
mod tests;
