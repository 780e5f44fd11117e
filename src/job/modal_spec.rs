//! The modal stage's part of a job spec, checked from the spec alone.

use super::{CantileverSpec, JobSpec, SpecError, reject};
use crate::modal::beam::Beam;
use crate::modal::{self, CantileverModel, ModalSpec};
use crate::track::Direction;

/// The modal stage's part of a job, checked: what it reads from `spec` alone (the
/// recording's checks are [`super::Job::parse`]'s), so stored specs can be analysed again.
pub fn modal_spec(spec: &JobSpec) -> Result<ModalSpec, SpecError> {
    if !(1..=64).contains(&spec.max_modes) {
        return Err(reject("max_modes", "must be 1 to 64"));
    }
    let options = spec.spectrum;
    if ![1, 2, 4, 8, 16].contains(&options.zero_pad) {
        return Err(reject("spectrum.zero_pad", "must be 1, 2, 4, 8 or 16"));
    }
    let reference = spec.reference.clone().unwrap_or_default();
    let mut reference_series = Vec::new();
    for (i, s) in reference.series.iter().enumerate() {
        if !spec.rois.iter().any(|r| r.name == s.roi) {
            return Err(reject(
                format!("reference.series[{i}].roi"),
                format!("no ROI named {:?}", s.roi),
            ));
        }
        for (dir, values) in [(Direction::X, &s.dx), (Direction::Y, &s.dy)] {
            if let Some(v) = values {
                if v.iter().any(|x| !x.is_finite()) {
                    let name = if dir == Direction::X { "dx" } else { "dy" };
                    return Err(reject(
                        format!("reference.series[{i}].{name}"),
                        "values must be finite numbers",
                    ));
                }
                reference_series.push(modal::ReferenceSeries {
                    roi: s.roi.clone(),
                    direction: dir,
                    values: v.clone(),
                });
            }
        }
    }
    for (i, s) in reference.mode_shapes.iter().enumerate() {
        if s.shape.len() != spec.rois.len() {
            return Err(reject(
                format!("reference.mode_shapes[{i}].shape"),
                format!("has {} values for {} ROIs", s.shape.len(), spec.rois.len()),
            ));
        }
        if s.shape.iter().any(|x| !x.is_finite()) || s.shape.iter().all(|x| *x == 0.0) {
            return Err(reject(
                format!("reference.mode_shapes[{i}].shape"),
                "must be finite numbers, not all zero",
            ));
        }
    }
    let cantilever = match &reference.cantilever {
        None => None,
        Some(c) => Some(cantilever_model(c, spec.rois.len())?),
    };
    Ok(ModalSpec {
        rois: spec.rois.iter().map(|r| r.name.clone()).collect(),
        directions: spec.rois.iter().map(|r| r.direction).collect(),
        bands: spec.bands.iter().map(|b| (b.low_hz, b.high_hz)).collect(),
        max_modes: spec.max_modes as usize,
        ods: spec.ods,
        spectrum: options,
        reference_series,
        reference_shapes: reference.mode_shapes,
        cantilever,
    })
}

fn cantilever_model(c: &CantileverSpec, rois: usize) -> Result<CantileverModel, SpecError> {
    let field = |f: &str| format!("reference.cantilever.{f}");
    for (name, v) in [
        ("length_m", c.length_m),
        ("youngs_modulus_pa", c.youngs_modulus_pa),
        ("density_kg_m3", c.density_kg_m3),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(reject(field(name), "must be > 0"));
        }
    }
    let (area_m2, second_moment_m4) = c
        .section
        .properties()
        .map_err(|reason| reject(field("section"), reason))?;
    let positions_m: Vec<f64> = match (&c.positions_m, &c.positions_px, c.metres_per_px) {
        (Some(m), None, None) => m.clone(),
        (None, Some(px), Some(scale)) if scale.is_finite() && scale > 0.0 => {
            px.iter().map(|p| p * scale).collect()
        }
        (None, Some(_), _) => {
            return Err(reject(
                field("metres_per_px"),
                "must be > 0 with positions_px",
            ));
        }
        _ => {
            return Err(reject(
                field("positions_m"),
                "give positions_m, or positions_px with metres_per_px",
            ));
        }
    };
    let name = if c.positions_m.is_some() {
        "positions_m"
    } else {
        "positions_px"
    };
    if positions_m.len() != rois {
        return Err(reject(
            field(name),
            format!("has {} positions for {rois} ROIs", positions_m.len()),
        ));
    }
    if positions_m
        .iter()
        .any(|x| !(x.is_finite() && (0.0..=c.length_m).contains(x)))
    {
        return Err(reject(
            field(name),
            format!(
                "every position must lie on the beam, 0 to {} m from the clamp",
                c.length_m
            ),
        ));
    }
    if !(1..=200).contains(&c.elements) {
        return Err(reject(field("elements"), "must be 1 to 200"));
    }
    Ok(CantileverModel {
        beam: Beam {
            length_m: c.length_m,
            youngs_modulus_pa: c.youngs_modulus_pa,
            density_kg_m3: c.density_kg_m3,
            area_m2,
            second_moment_m4,
        },
        positions_m,
        elements: c.elements as usize,
    })
}
