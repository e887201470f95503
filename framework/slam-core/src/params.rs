//! Plugin parameters: typed, documented, with defaults and valid ranges.
//!
//! A plugin declares its parameters once with [`params!`](crate::params!). The declaration
//! yields the struct the plugin uses, the specs the host validates pipeline files against
//! (so errors carry file, line and column), and the conversion from validated values.

use std::collections::BTreeMap;
use std::fmt;

/// A parameter's type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamKind {
    Float,
    Int,
    Bool,
    Str,
}

impl fmt::Display for ParamKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ParamKind::Float => "float",
            ParamKind::Int => "integer",
            ParamKind::Bool => "boolean",
            ParamKind::Str => "string",
        })
    }
}

/// A parameter value.
#[derive(Clone, Debug, PartialEq)]
pub enum ParamValue {
    Float(f64),
    Int(i64),
    Bool(bool),
    Str(String),
}

impl ParamValue {
    pub fn kind(&self) -> ParamKind {
        match self {
            ParamValue::Float(_) => ParamKind::Float,
            ParamValue::Int(_) => ParamKind::Int,
            ParamValue::Bool(_) => ParamKind::Bool,
            ParamValue::Str(_) => ParamKind::Str,
        }
    }

    pub fn to_toml(&self) -> toml::Value {
        match self {
            ParamValue::Float(v) => toml::Value::Float(*v),
            ParamValue::Int(v) => toml::Value::Integer(*v),
            ParamValue::Bool(v) => toml::Value::Boolean(*v),
            ParamValue::Str(v) => toml::Value::String(v.clone()),
        }
    }

    /// Converts a TOML value to the given kind; integers are accepted where floats are due.
    pub fn from_toml(v: &toml::Value, kind: ParamKind) -> Result<ParamValue, String> {
        match (kind, v) {
            (ParamKind::Float, toml::Value::Float(f)) => Ok(ParamValue::Float(*f)),
            (ParamKind::Float, toml::Value::Integer(i)) => Ok(ParamValue::Float(*i as f64)),
            (ParamKind::Int, toml::Value::Integer(i)) => Ok(ParamValue::Int(*i)),
            (ParamKind::Bool, toml::Value::Boolean(b)) => Ok(ParamValue::Bool(*b)),
            (ParamKind::Str, toml::Value::String(s)) => Ok(ParamValue::Str(s.clone())),
            (k, v) => Err(format!("expected {k}, found {}", v.type_str())),
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match self {
            ParamValue::Float(v) => Some(*v),
            ParamValue::Int(v) => Some(*v as f64),
            _ => None,
        }
    }
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Float(v) => write!(f, "{v:?}"),
            ParamValue::Int(v) => write!(f, "{v}"),
            ParamValue::Bool(v) => write!(f, "{v}"),
            ParamValue::Str(v) => write!(f, "{v:?}"),
        }
    }
}

/// Rust types that can be parameters.
pub trait ParamType: Sized + Clone {
    const KIND: ParamKind;
    fn to_value(&self) -> ParamValue;
    fn from_value(v: &ParamValue) -> Option<Self>;
}

impl ParamType for f64 {
    const KIND: ParamKind = ParamKind::Float;
    fn to_value(&self) -> ParamValue {
        ParamValue::Float(*self)
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        v.as_f64()
    }
}

macro_rules! int_param {
    ($($t:ty),*) => {$(
        impl ParamType for $t {
            const KIND: ParamKind = ParamKind::Int;
            fn to_value(&self) -> ParamValue {
                ParamValue::Int(*self as i64)
            }
            fn from_value(v: &ParamValue) -> Option<Self> {
                match v {
                    ParamValue::Int(i) => <$t>::try_from(*i).ok(),
                    _ => None,
                }
            }
        }
    )*};
}
int_param!(i64, i32, u32, u64, usize);

impl ParamType for bool {
    const KIND: ParamKind = ParamKind::Bool;
    fn to_value(&self) -> ParamValue {
        ParamValue::Bool(*self)
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Bool(b) => Some(*b),
            _ => None,
        }
    }
}

impl ParamType for String {
    const KIND: ParamKind = ParamKind::Str;
    fn to_value(&self) -> ParamValue {
        ParamValue::Str(self.clone())
    }
    fn from_value(v: &ParamValue) -> Option<Self> {
        match v {
            ParamValue::Str(s) => Some(s.clone()),
            _ => None,
        }
    }
}

/// What the host knows about one parameter.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSpec {
    pub name: String,
    pub kind: ParamKind,
    pub default: ParamValue,
    /// Inclusive bounds for numbers.
    pub min: Option<f64>,
    pub max: Option<f64>,
    /// Allowed values for strings; empty means any.
    pub choices: Vec<String>,
    pub doc: String,
}

impl ParamSpec {
    pub fn new<T: ParamType>(name: &str, default: T, doc: &str) -> Self {
        ParamSpec {
            name: name.to_owned(),
            kind: T::KIND,
            default: default.to_value(),
            min: None,
            max: None,
            choices: Vec::new(),
            doc: doc.trim().to_owned(),
        }
    }

    pub fn range(mut self, min: f64, max: f64) -> Self {
        self.min = Some(min);
        self.max = Some(max);
        self
    }

    pub fn choices(mut self, choices: &[&str]) -> Self {
        self.choices = choices.iter().map(|s| s.to_string()).collect();
        self
    }

    /// Checks a value of the right kind against bounds and choices.
    pub fn check(&self, v: &ParamValue) -> Result<(), String> {
        if v.kind() != self.kind && !(self.kind == ParamKind::Float && v.kind() == ParamKind::Int) {
            return Err(format!("expected {}, found {}", self.kind, v.kind()));
        }
        if let Some(x) = v.as_f64() {
            if !x.is_finite() {
                return Err(format!("{x} is not a finite number"));
            }
            let (lo, hi) = (
                self.min.unwrap_or(f64::NEG_INFINITY),
                self.max.unwrap_or(f64::INFINITY),
            );
            if x < lo || x > hi {
                return Err(format!(
                    "{} is out of range [{}, {}]",
                    v,
                    fmt_bound(self.min),
                    fmt_bound(self.max)
                ));
            }
        }
        if let ParamValue::Str(s) = v
            && !self.choices.is_empty()
            && !self.choices.iter().any(|c| c == s)
        {
            return Err(format!("{s:?} is not one of {}", self.choices.join(", ")));
        }
        Ok(())
    }
}

fn fmt_bound(b: Option<f64>) -> String {
    b.map_or("∞".to_owned(), |v| format!("{v}"))
}

/// Validated parameter values by name, defaults filled in.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParamValues(pub BTreeMap<String, ParamValue>);

impl ParamValues {
    /// The defaults of a spec list.
    pub fn defaults(specs: &[ParamSpec]) -> Self {
        ParamValues(
            specs
                .iter()
                .map(|s| (s.name.clone(), s.default.clone()))
                .collect(),
        )
    }

    pub fn get<T: ParamType>(&self, name: &str, default: T) -> Result<T, String> {
        match self.0.get(name) {
            None => Ok(default),
            Some(v) => T::from_value(v)
                .ok_or_else(|| format!("parameter `{name}`: expected {}, found {v}", T::KIND)),
        }
    }

    /// As a TOML table string: how parameters cross the plugin ABI.
    pub fn to_toml_string(&self) -> String {
        let t: toml::Table = self
            .0
            .iter()
            .map(|(k, v)| (k.clone(), v.to_toml()))
            .collect();
        toml::to_string(&t).expect("a flat table of scalars serialises")
    }

    /// Parses what `to_toml_string` wrote, typed by `specs`, checking every key.
    pub fn from_toml_str(s: &str, specs: &[ParamSpec]) -> Result<Self, String> {
        let t: toml::Table = s
            .parse()
            .map_err(|e: toml::de::Error| e.message().to_owned())?;
        let mut out = ParamValues::defaults(specs);
        for (k, v) in &t {
            let spec = specs
                .iter()
                .find(|s| &s.name == k)
                .ok_or_else(|| format!("unknown parameter `{k}`"))?;
            let pv =
                ParamValue::from_toml(v, spec.kind).map_err(|e| format!("parameter `{k}`: {e}"))?;
            spec.check(&pv)
                .map_err(|e| format!("parameter `{k}`: {e}"))?;
            out.0.insert(k.clone(), pv);
        }
        Ok(out)
    }
}

/// Implemented by [`params!`](crate::params!) structs.
pub trait Params: Sized {
    fn specs() -> Vec<ParamSpec>;
    fn from_values(values: &ParamValues) -> Result<Self, String>;
    /// The values these parameters hold, under their names (what [`Params::from_values`]
    /// reads back): how a host hands a role's keys through the plugin ABI as TOML.
    fn to_values(&self) -> ParamValues;
}

/// Declares a plugin's parameter struct:
///
/// ```
/// slam_core::params! {
///     /// Parameters of an example matcher.
///     pub struct ExampleParams {
///         /// Translation step, metres.
///         step: f64 = 0.05, range(0.0, 1.0);
///         /// Which score to use.
///         score: String = "sum".to_string(), one_of("sum", "mean");
///         iterations: u32 = 5;
///     }
/// }
/// use slam_core::params::Params;
/// assert_eq!(ExampleParams::default().iterations, 5);
/// assert_eq!(ExampleParams::specs()[0].max, Some(1.0));
/// ```
#[macro_export]
macro_rules! params {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                $field:ident : $ty:ty = $default:expr
                $(, range($min:expr, $max:expr))?
                $(, one_of($($choice:literal),+ $(,)?))?
                ;
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq)]
        $vis struct $name {
            $( $(#[doc = $doc])* pub $field: $ty, )*
        }

        impl ::core::default::Default for $name {
            fn default() -> Self {
                Self { $( $field: $default, )* }
            }
        }

        impl $crate::params::Params for $name {
            fn specs() -> ::std::vec::Vec<$crate::params::ParamSpec> {
                ::std::vec![$(
                    $crate::params::ParamSpec::new::<$ty>(
                        stringify!($field),
                        $default,
                        concat!($($doc, "\n"),*),
                    )
                    $(.range(($min) as f64, ($max) as f64))?
                    $(.choices(&[$($choice),+]))?
                ),*]
            }

            fn from_values(v: &$crate::params::ParamValues) -> ::std::result::Result<Self, ::std::string::String> {
                Ok(Self { $( $field: v.get::<$ty>(stringify!($field), $default)?, )* })
            }

            fn to_values(&self) -> $crate::params::ParamValues {
                $crate::params::ParamValues(::std::collections::BTreeMap::from([$(
                    (
                        stringify!($field).to_owned(),
                        $crate::params::ParamType::to_value(&self.$field),
                    ),
                )*]))
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::params! {
        /// Test parameters.
        pub struct TestParams {
            /// A float.
            sigma: f64 = 0.1, range(0.0, 2.0);
            /// A count.
            count: u32 = 7, range(1, 100);
            flag: bool = true;
            mode: String = "a".to_string(), one_of("a", "b");
        }
    }

    #[test]
    fn specs_carry_defaults_docs_and_bounds() {
        let s = TestParams::specs();
        assert_eq!(s.len(), 4);
        assert_eq!(s[0].name, "sigma");
        assert_eq!(s[0].doc, "A float.");
        assert_eq!((s[1].min, s[1].max), (Some(1.0), Some(100.0)));
        assert_eq!(s[3].choices, vec!["a", "b"]);
        assert_eq!(
            TestParams::from_values(&ParamValues::defaults(&s)).unwrap(),
            TestParams::default()
        );
        let p = TestParams {
            sigma: 1.25,
            count: 3,
            flag: false,
            mode: "b".into(),
        };
        let text = p.to_values().to_toml_string();
        let back = ParamValues::from_toml_str(&text, &s).unwrap();
        assert_eq!(TestParams::from_values(&back).unwrap(), p, "{text}");
    }

    #[test]
    fn toml_round_trip_and_checks() {
        let s = TestParams::specs();
        let mut v = ParamValues::defaults(&s);
        v.0.insert("sigma".into(), ParamValue::Float(1.5));
        let back = ParamValues::from_toml_str(&v.to_toml_string(), &s).unwrap();
        assert_eq!(back, v);
        assert!(
            ParamValues::from_toml_str("sigma = 3.0", &s)
                .unwrap_err()
                .contains("out of range")
        );
        assert!(
            ParamValues::from_toml_str("mode = \"c\"", &s)
                .unwrap_err()
                .contains("not one of")
        );
        assert!(
            ParamValues::from_toml_str("bogus = 1", &s)
                .unwrap_err()
                .contains("unknown")
        );
        assert!(
            ParamValues::from_toml_str("count = 1.5", &s)
                .unwrap_err()
                .contains("expected integer")
        );
    }
}
