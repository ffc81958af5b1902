//! The dump names of the oracle interface (docs/spec.md section 9), as
//! typed values: the loop writes them, `compare` classifies them and the
//! replay predictor reads them, all through this module. A port writes the
//! same strings.
//!
//! | name | level | stage |
//! |---|---|---|
//! | `points/init`, `points/crop` | geometry | geometry |
//! | `init/TCO`, `init/K` | geometry | geometry |
//! | `iterNN/TCO_in`, `K_in`, `points_uv`, `box_render`, `box_crop`, `K_crop_in` | geometry | geometry |
//! | `iterNN/crop` | images | crop |
//! | `iterNN/render` | images | render |
//! | `iterNN/net_input` | full | render |
//! | `iterNN/net/layer1` .. `layer4` | full | network |
//! | `iterNN/features`, `iterNN/outputs` | geometry | network |
//! | `iterNN/K_out`, `box_crop_out`, `K_crop_out`, `TCO_out` | geometry | geometry |
//! | `final/TCO`, `final/K` | geometry | geometry |
//!
//! `NN` is the 1-based iteration over the whole run, two digits at least.

use std::fmt;

use serde::{Deserialize, Serialize};

/// How much a run writes into its dump; each level includes the ones
/// before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DumpLevel {
    /// Points, poses, intrinsics, boxes, projected points, network outputs
    /// and features.
    Geometry,
    /// Also the image crop and the render of every iteration.
    Images,
    /// Also the network input and the layer1..layer4 activation taps.
    Full,
}

/// Pipeline stages that carry their own default tolerance in `compare`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Poses, intrinsics, boxes, projected points, update outputs.
    Geometry,
    /// The roi_align image crop.
    Crop,
    /// Rasterised outputs: render, mask, depth, triangle ids, net input.
    Render,
    /// Network activations, pooled features and the 10 outputs.
    Network,
}

impl Stage {
    /// The stage of a dump name (see [`stage_of`]).
    pub fn of(name: &str) -> Stage {
        stage_of(name)
    }
}

/// A tensor of one iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum IterTensor {
    /// `TCO^k`, 4 x 4.
    TcoIn,
    /// The K the iteration crops with, 3 x 3.
    KIn,
    /// Robust projections of the crop points, N x 2.
    PointsUv,
    /// The projected points' box, 4.
    BoxRender,
    /// The DeepIM crop box, 4.
    BoxCrop,
    /// Crop intrinsics, 3 x 3.
    KCropIn,
    /// roi_align crop, 3 x H x W.
    Crop,
    /// The render (u8), 3 x H x W.
    Render,
    /// Network input, 6 x H x W.
    NetInput,
    /// Activation tap `layer1`..`layer4`.
    Layer(u8),
    /// Pooled features.
    Features,
    /// The 10 network outputs.
    Outputs,
    /// `K` after the focal update.
    KOut,
    /// Crop box recomputed with `K_out`.
    BoxCropOut,
    /// Crop intrinsics with `K_out`.
    KCropOut,
    /// `TCO^{k+1}`.
    TcoOut,
}

const ITER_NAMES: [(IterTensor, &str); 15] = [
    (IterTensor::TcoIn, "TCO_in"),
    (IterTensor::KIn, "K_in"),
    (IterTensor::PointsUv, "points_uv"),
    (IterTensor::BoxRender, "box_render"),
    (IterTensor::BoxCrop, "box_crop"),
    (IterTensor::KCropIn, "K_crop_in"),
    (IterTensor::Crop, "crop"),
    (IterTensor::Render, "render"),
    (IterTensor::NetInput, "net_input"),
    (IterTensor::Features, "features"),
    (IterTensor::Outputs, "outputs"),
    (IterTensor::KOut, "K_out"),
    (IterTensor::BoxCropOut, "box_crop_out"),
    (IterTensor::KCropOut, "K_crop_out"),
    (IterTensor::TcoOut, "TCO_out"),
];

/// A dump name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Name {
    /// The points the initialisation uses (the mesh's points), N x 3.
    InitPoints,
    /// The points the crop boxes use (release: the 2000-point subset), N x 3.
    CropPoints,
    /// `theta^0` pose.
    InitTco,
    /// `theta^0` intrinsics.
    InitK,
    /// A tensor of iteration `index` (1-based).
    Iter(usize, IterTensor),
    /// The final pose.
    FinalTco,
    /// The final intrinsics.
    FinalK,
}

impl Name {
    /// Parse a dump name; `None` for a name outside the interface.
    pub fn parse(s: &str) -> Option<Name> {
        match s {
            "points/init" => return Some(Name::InitPoints),
            "points/crop" => return Some(Name::CropPoints),
            "init/TCO" => return Some(Name::InitTco),
            "init/K" => return Some(Name::InitK),
            "final/TCO" => return Some(Name::FinalTco),
            "final/K" => return Some(Name::FinalK),
            _ => {}
        }
        let rest = s.strip_prefix("iter")?;
        let (num, tail) = rest.split_once('/')?;
        if num.len() < 2 || !num.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let index: usize = num.parse().ok()?;
        if index == 0 || format!("{index:02}") != num {
            return None;
        }
        let t = if let Some(l) = tail.strip_prefix("net/layer") {
            match l {
                "1" | "2" | "3" | "4" => IterTensor::Layer(l.as_bytes()[0] - b'0'),
                _ => return None,
            }
        } else {
            ITER_NAMES.iter().find(|(_, n)| *n == tail)?.0
        };
        Some(Name::Iter(index, t))
    }

    /// The lowest dump level that writes this tensor.
    pub fn level(&self) -> DumpLevel {
        match self {
            Name::Iter(_, IterTensor::Crop | IterTensor::Render) => DumpLevel::Images,
            Name::Iter(_, IterTensor::NetInput | IterTensor::Layer(_)) => DumpLevel::Full,
            _ => DumpLevel::Geometry,
        }
    }

    /// The stage whose tolerance applies.
    pub fn stage(&self) -> Stage {
        match self {
            Name::Iter(_, IterTensor::Crop) => Stage::Crop,
            Name::Iter(_, IterTensor::Render | IterTensor::NetInput) => Stage::Render,
            Name::Iter(_, IterTensor::Layer(_) | IterTensor::Features | IterTensor::Outputs) => {
                Stage::Network
            }
            _ => Stage::Geometry,
        }
    }

    /// The iteration of an `iterNN/...` name.
    pub fn iteration(&self) -> Option<usize> {
        match self {
            Name::Iter(i, _) => Some(*i),
            _ => None,
        }
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Name::InitPoints => f.write_str("points/init"),
            Name::CropPoints => f.write_str("points/crop"),
            Name::InitTco => f.write_str("init/TCO"),
            Name::InitK => f.write_str("init/K"),
            Name::FinalTco => f.write_str("final/TCO"),
            Name::FinalK => f.write_str("final/K"),
            Name::Iter(i, IterTensor::Layer(l)) => write!(f, "iter{i:02}/net/layer{l}"),
            Name::Iter(i, t) => {
                let n = ITER_NAMES
                    .iter()
                    .find(|(x, _)| x == t)
                    .map(|(_, n)| *n)
                    .unwrap_or("?");
                write!(f, "iter{i:02}/{n}")
            }
        }
    }
}

/// `Name::Iter(index, t).to_string()`.
pub fn iter_name(index: usize, t: IterTensor) -> String {
    Name::Iter(index, t).to_string()
}

/// The stage of any name: the interface's own classification, and for a
/// name outside it (a port's extra tensors) a guess from its last part.
pub fn stage_of(name: &str) -> Stage {
    if let Some(n) = Name::parse(name) {
        return n.stage();
    }
    let last = name.rsplit('/').next().unwrap_or(name);
    if name.contains("/net/") || last == "features" || last == "outputs" {
        Stage::Network
    } else if last == "crop" {
        Stage::Crop
    } else if matches!(
        last,
        "render" | "mask" | "depth" | "triangle_id" | "net_input" | "barycentric"
    ) {
        Stage::Render
    } else {
        Stage::Geometry
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_round_trips() {
        let mut all = vec![
            Name::InitPoints,
            Name::CropPoints,
            Name::InitTco,
            Name::InitK,
            Name::FinalTco,
            Name::FinalK,
        ];
        for (t, _) in ITER_NAMES {
            all.push(Name::Iter(3, t));
            all.push(Name::Iter(117, t));
        }
        for l in 1..=4 {
            all.push(Name::Iter(12, IterTensor::Layer(l)));
        }
        for n in all {
            assert_eq!(Name::parse(&n.to_string()), Some(n), "{n}");
        }
        assert_eq!(iter_name(2, IterTensor::Outputs), "iter02/outputs");
        assert_eq!(iter_name(3, IterTensor::Layer(2)), "iter03/net/layer2");
    }

    #[test]
    fn foreign_names_are_not_parsed() {
        for s in [
            "iter1/outputs",
            "iter00/outputs",
            "iter002/crop",
            "iter01/net/layer5",
            "x",
            "iter01/other",
        ] {
            assert_eq!(Name::parse(s), None, "{s}");
        }
    }

    #[test]
    fn stages_and_levels() {
        assert_eq!(stage_of("iter01/net/layer3"), Stage::Network);
        assert_eq!(stage_of("iter01/outputs"), Stage::Network);
        assert_eq!(stage_of("iter12/crop"), Stage::Crop);
        assert_eq!(stage_of("iter12/render"), Stage::Render);
        assert_eq!(stage_of("init/TCO"), Stage::Geometry);
        assert_eq!(stage_of("port/extra/mask"), Stage::Render);
        assert_eq!(
            Name::parse("iter01/crop").unwrap().level(),
            DumpLevel::Images
        );
        assert_eq!(
            Name::parse("iter01/net_input").unwrap().level(),
            DumpLevel::Full
        );
        assert_eq!(
            Name::parse("iter01/features").unwrap().level(),
            DumpLevel::Geometry
        );
    }
}
