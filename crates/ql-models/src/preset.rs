//! Named model sizes: one name for both stages' configurations and the learning rate they
//! train with.
//!
//! | preset | Stage I | Stage II | half-precision files | for |
//! |---|---|---|---|---|
//! | [`Nano`](Preset::Nano) | hourglass 1-2-1 of width 128, 128 latents of width 128 | 2 anchor blocks of width 128 | a few MB | the model that ships with the repository |
//! | [`Tiny`](Preset::Tiny) | hourglass 2-4-2 of width 256, 256 latents of width 256 | 4 anchor blocks of width 256 | about 40 MB | CPU experiments and the benchmarks |
//! | [`Paper`](Preset::Paper) | the paper's 8-16-8 of width 1,536 | 8 anchor blocks of width 768 | GBs | GPUs |

use std::fmt;
use std::str::FromStr;

use crate::anchor::AnchorModelConfig;
use crate::encoder::PointEncoderConfig;
use crate::hourglass::HourglassConfig;
use crate::link::LinkModelConfig;

/// A named size of both stages (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    /// Small enough to ship in a repository.
    Nano,
    /// Trains on two CPU cores; the benchmarks' size.
    Tiny,
    /// The paper's sizes.
    Paper,
}

impl Preset {
    /// Every preset, smallest first.
    pub const ALL: [Preset; 3] = [Preset::Nano, Preset::Tiny, Preset::Paper];

    /// The name `--preset` takes.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Nano => "nano",
            Preset::Tiny => "tiny",
            Preset::Paper => "paper",
        }
    }

    /// The point encoder both stages use.
    pub fn encoder(self) -> PointEncoderConfig {
        match self {
            // 2,048 points to 128 latents of width 128, one self-attention layer.
            Preset::Nano => PointEncoderConfig::new(128, 128, 4, 512, 1, 2048),
            Preset::Tiny => PointEncoderConfig::tiny(),
            Preset::Paper => PointEncoderConfig::paper(),
        }
    }

    /// Stage I's configuration for a vocabulary of `vocab_size` tokens.
    pub fn anchors(self, vocab_size: usize) -> AnchorModelConfig {
        match self {
            // 1-2-1 blocks of width 128, 4 heads, feed-forward 512; the tiny preset's context.
            Preset::Nano => AnchorModelConfig::new(self.encoder(), HourglassConfig::new(vocab_size, 128, 4, 512, [1, 2, 1], 128, 3072)),
            Preset::Tiny => AnchorModelConfig::tiny(vocab_size),
            Preset::Paper => AnchorModelConfig::paper(vocab_size),
        }
    }

    /// Stage II's configuration.
    pub fn links(self) -> LinkModelConfig {
        match self {
            // 2 anchor blocks of width 128, 4 heads, feed-forward 512, D = 64.
            Preset::Nano => LinkModelConfig::new(self.encoder(), 128, 4, 512, 2, 64),
            Preset::Tiny => LinkModelConfig::tiny(),
            Preset::Paper => LinkModelConfig::paper(),
        }
    }

    /// The peak learning rate a run of this size starts from unless told otherwise.
    pub fn lr(self) -> f64 {
        match self {
            Preset::Nano | Preset::Tiny => 1e-3,
            Preset::Paper => 1e-4,
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown preset name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown preset `{0}`: nano, tiny or paper")]
pub struct UnknownPreset(pub String);

impl FromStr for Preset {
    type Err = UnknownPreset;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| UnknownPreset(s.to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>(), Ok(p));
        }
        assert_eq!("small".parse::<Preset>(), Err(UnknownPreset("small".into())));
    }

    #[test]
    fn the_presets_keep_their_stages_compatible() {
        for p in Preset::ALL {
            let a = p.anchors(ql_token::Vocab::default().size() as usize);
            assert_eq!(a.decoder.d_context, a.encoder.width, "{p}: Stage I's decoder must read its encoder's width");
            assert_eq!(a.decoder.width % a.decoder.n_heads, 0, "{p}");
            let l = p.links();
            assert_eq!(l.width % l.n_heads, 0, "{p}");
        }
    }
}
