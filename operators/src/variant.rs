//! The methods the paper compares (Section IV-B): DALL-E-Bot, its two variants and the two
//! zero-shot baselines. One name, `layout.mode`, chooses the method; the nodes whose work
//! differs between methods (selection, layout, the arm's closed loop) take it from there.

use std::str::FromStr;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// Sample, filter, match, correct the size mismatch (Section III).
    DallEBot,
    /// No filtering: the first generated image, whatever it shows; unmatched real objects
    /// placed at random without collisions.
    Nf,
    /// Auto-regressive: one object per generated image, each placed object kept in the next
    /// image; no size-mismatch correction, no rejection for a wrong count.
    Ar,
    /// Random poses without collisions.
    RandNoColl,
    /// Evenly in a straight line, parallel.
    Geometric,
}

impl Variant {
    pub const ALL: [Variant; 5] = [
        Variant::DallEBot,
        Variant::Nf,
        Variant::Ar,
        Variant::RandNoColl,
        Variant::Geometric,
    ];

    /// The name `layout.mode` takes.
    pub fn name(self) -> &'static str {
        match self {
            Variant::DallEBot => "dall-e-bot",
            Variant::Nf => "nf",
            Variant::Ar => "ar",
            Variant::RandNoColl => "rand-no-coll",
            Variant::Geometric => "geometric",
        }
    }

    /// Which of selection's checks reject a candidate.
    pub fn filtering(self) -> Filtering {
        match self {
            Variant::Nf => Filtering::FirstImage,
            Variant::Ar => Filtering::NoCount,
            _ => Filtering::Full,
        }
    }

    /// The names, for help texts.
    pub fn names() -> String {
        let names: Vec<&str> = Self::ALL.iter().map(|v| v.name()).collect();
        names.join(", ")
    }
}

impl FromStr for Variant {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| format!("unknown mode `{s}`: use {}", Self::names()))
    }
}

/// What selection rejects a candidate for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filtering {
    /// A wrong number of objects, or movable objects that overlap (Section III-D).
    Full,
    /// Overlaps only: the auto-regressive variant takes an image with a wrong count.
    NoCount,
    /// Nothing: the first image of the first batch is the goal.
    FirstImage,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for v in Variant::ALL {
            assert_eq!(v.name().parse::<Variant>(), Ok(v));
        }
        let e = "nff".parse::<Variant>().unwrap_err();
        assert!(
            e.contains("dall-e-bot, nf, ar, rand-no-coll, geometric"),
            "{e}"
        );
    }
}
