//! One name table per enum: [`named_enum!`](crate::named_enum) declares a plain enum together with the names of its
//! variants, and derives from that single table its serde form (a string), `FromStr` (with an error
//! listing the accepted names), `Display`, and clap's `ValueEnum` (so command-line help and
//! validation come from the same names). Every enum that a user spells in a config file, a study
//! spec or on the command line is declared with it.

/// A name that is not one of an enum's names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} {got:?}; expected one of {expected:?}")]
pub struct UnknownName {
    pub what: &'static str,
    pub got: String,
    pub expected: &'static [&'static str],
}

/// Re-exports for the macro's expansion in other crates.
#[doc(hidden)]
pub mod reexport {
    pub use clap;
    pub use serde;
}

/// Declares `enum T` with a name per variant; see the module docs.
///
/// ```
/// geometry::named_enum! {
///     /// Which fruit.
///     pub enum Fruit: "fruit" {
///         /// Round.
///         Apple = "apple",
///         Pear = "pear",
///     }
/// }
/// assert_eq!("pear".parse::<Fruit>().unwrap(), Fruit::Pear);
/// assert_eq!(Fruit::Apple.to_string(), "apple");
/// assert!("plum".parse::<Fruit>().unwrap_err().to_string().contains("expected one of [\"apple\", \"pear\"]"));
/// ```
#[macro_export]
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident : $what:literal {
            $( $(#[$vmeta:meta])* $variant:ident = $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
        $vis enum $name {
            $( $(#[$vmeta])* $variant ),+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            /// The names of [`Self::ALL`], in the same order.
            pub const NAMES: &'static [&'static str] = &[$($text),+];

            /// The name used in configs, specs, results and on the command line.
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }
        }

        impl ::std::fmt::Display for $name {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl ::std::str::FromStr for $name {
            type Err = $crate::names::UnknownName;
            fn from_str(s: &str) -> ::std::result::Result<Self, Self::Err> {
                match s {
                    $($text => Ok($name::$variant),)+
                    _ => Err($crate::names::UnknownName { what: $what, got: s.to_string(), expected: Self::NAMES }),
                }
            }
        }

        impl $crate::names::reexport::serde::Serialize for $name {
            fn serialize<S: $crate::names::reexport::serde::Serializer>(
                &self,
                s: S,
            ) -> ::std::result::Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }

        impl<'de> $crate::names::reexport::serde::Deserialize<'de> for $name {
            fn deserialize<D: $crate::names::reexport::serde::Deserializer<'de>>(
                d: D,
            ) -> ::std::result::Result<Self, D::Error> {
                let s = <::std::string::String as $crate::names::reexport::serde::Deserialize>::deserialize(d)?;
                s.parse().map_err(<D::Error as $crate::names::reexport::serde::de::Error>::custom)
            }
        }

        impl $crate::names::reexport::clap::ValueEnum for $name {
            fn value_variants<'a>() -> &'a [Self] {
                Self::ALL
            }
            fn to_possible_value(&self) -> Option<$crate::names::reexport::clap::builder::PossibleValue> {
                Some($crate::names::reexport::clap::builder::PossibleValue::new(self.name()))
            }
        }
    };
}

#[cfg(test)]
mod tests {
    crate::named_enum! {
        enum Colour: "colour" {
            Red = "red",
            DarkBlue = "dark-blue",
        }
    }

    #[test]
    fn one_table_drives_serde_fromstr_display_and_clap() {
        use clap::ValueEnum;
        for &c in Colour::ALL {
            assert_eq!(c.name().parse::<Colour>().unwrap(), c);
            assert_eq!(c.to_string(), c.name());
            assert_eq!(serde_json::to_string(&c).unwrap(), format!("\"{}\"", c.name()));
            assert_eq!(serde_json::from_str::<Colour>(&format!("\"{}\"", c.name())).unwrap(), c);
            assert_eq!(<Colour as ValueEnum>::from_str(c.name(), false).unwrap(), c);
        }
        let err = "green".parse::<Colour>().unwrap_err().to_string();
        assert_eq!(err, "unknown colour \"green\"; expected one of [\"red\", \"dark-blue\"]");
        assert!(serde_json::from_str::<Colour>("\"green\"").unwrap_err().to_string().contains("dark-blue"));
    }
}
