use super::*;
use crate::modal::beam::Beam;

fn spec() -> JobSpec {
    serde_json::from_value(serde_json::json!({
        "rois": [{ "name": "a", "x": 10, "y": 10, "width": 40, "height": 40 }]
    }))
    .unwrap()
}

fn rec() -> RecordingInfo {
    RecordingInfo {
        width: 100,
        height: 80,
        fps: 100.0,
        frame_count: 50,
    }
}

fn parse(s: &JobSpec) -> Result<Job, SpecError> {
    Job::parse(s, rec(), |m| m == "builtin", &JobLimits::default())
}

#[test]
fn every_method_of_the_contract_parses_with_its_options() {
    for (name, want) in [
        ("hed-pf", Method::HedPf),
        ("pme", Method::Pme(PmeOptions::default())),
        ("threshold", Method::Threshold(ThresholdOptions::default())),
        ("template", Method::Template(TemplateOptions::default())),
    ] {
        let mut s = spec();
        s.method = name.into();
        assert_eq!(parse(&s).unwrap().method, want, "{name}");
    }
    // The template's room to move is padding around the ROI.
    assert_eq!(
        Method::Template(TemplateOptions::default()).extra_padding(40, 40),
        15
    );
}

#[test]
fn defaults_follow_the_contract() {
    let job = parse(&spec()).unwrap();
    assert_eq!(job.method, Method::HedPf);
    assert_eq!(job.filter.particles, 5000);
    assert_eq!(job.edge_model, "builtin");
    assert_eq!(job.modal.max_modes, 4);
    assert_eq!(job.seed, 0);
}

#[test]
fn m_is_set_once_and_a_stored_spec_reads_back_as_it_was_given() {
    let with = |filter: serde_json::Value| -> JobSpec {
        serde_json::from_value(serde_json::json!({
            "rois": [{ "name": "a", "x": 10, "y": 10, "width": 40, "height": 40 }],
            "particles": 2000,
            "filter": filter,
        }))
        .unwrap()
    };
    // The same M in both places is the same value given twice: accepted.
    let same = with(serde_json::json!({ "particles": 2000, "sigma_rgb": 50.0 }));
    let job = parse(&same).unwrap();
    assert_eq!((job.filter.particles, job.filter.sigma_rgb), (2000, 50.0));
    // Another is an error naming the field, not a silent choice of one.
    let other = with(serde_json::json!({ "particles": 9000 }));
    assert_eq!(parse(&other).unwrap_err().field, "filter.particles");
    // The stored form (the spec serialised) parses to the same spec, and names M in
    // `filter` only where the request did.
    for spec in [same, with(serde_json::json!({ "reading": "map" }))] {
        let text = serde_json::to_string(&spec).unwrap();
        let back: JobSpec = serde_json::from_str(&text).unwrap();
        assert_eq!(back.filter, spec.filter);
        let stored: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            stored["filter"].get("particles").is_some(),
            spec.filter.unwrap().particles.is_some(),
            "{text}"
        );
    }
    // A filter field of the wrong kind is still refused when deserialising.
    let bad: Result<JobSpec, _> = serde_json::from_value(serde_json::json!({
        "rois": [], "filter": { "nope": 1 }
    }));
    assert!(bad.unwrap_err().to_string().contains("nope"));
}

#[test]
fn a_band_preview_spans_one_period_of_its_centre_from_mid_recording() {
    let mut s = spec();
    // Centre √(4·9) = 6 Hz at 100 fps: 16.7 frames a period, 8 frames 2 apart.
    s.bands = band(4.0, 9.0, 10.0);
    let job = parse(&s).unwrap();
    assert_eq!(
        job.bands[0].preview_frames,
        vec![25, 27, 29, 31, 33, 35, 37, 39]
    );
    assert_eq!(job.magnification, magnify::Options::default());
    s.preview = Some(PreviewSpec {
        start_frame: Some(0),
        frames: Some(3),
        stride: Some(1),
    });
    assert_eq!(parse(&s).unwrap().bands[0].preview_frames, vec![0, 1, 2]);
}

type Change = Box<dyn Fn(&mut JobSpec)>;

fn band(low_hz: f64, high_hz: f64, alpha: f64) -> Vec<BandSpec> {
    vec![BandSpec {
        low_hz,
        high_hz,
        alpha,
    }]
}

/// The Table 2 beam with `changes` merged in.
fn cantilever(changes: serde_json::Value) -> Reference {
    let mut c = serde_json::json!({
        "length_m": 1.32, "youngs_modulus_pa": 69e9, "density_kg_m3": 2700.0,
        "section": { "shape": "tube", "width_m": 0.05, "height_m": 0.025, "wall_m": 0.003 }
    });
    for (k, v) in changes.as_object().unwrap() {
        c[k] = v.clone();
    }
    serde_json::from_value(serde_json::json!({ "cantilever": c })).unwrap()
}

#[test]
fn a_cantilever_reference_gives_the_modal_stage_its_beam() {
    let mut s = spec();
    s.reference = Some(cantilever(
        serde_json::json!({ "positions_px": [660.0], "metres_per_px": 1e-3 }),
    ));
    let job = parse(&s).unwrap();
    let c = job.modal.cantilever.unwrap();
    assert_eq!(c.positions_m, vec![0.66]);
    assert_eq!(c.elements, 20);
    assert_eq!(c.beam, Beam::table2());
}

#[test]
fn each_bad_field_is_named() {
    let cases: Vec<(Change, &str)> = vec![
        (Box::new(|s| s.rois[0].x = 70), "rois[0].x"),
        (Box::new(|s| s.rois[0].y = -1), "rois[0].y"),
        (Box::new(|s| s.rois[0].width = 4), "rois[0].width"),
        (Box::new(|s| s.rois[0].name = String::new()), "rois[0].name"),
        (Box::new(|s| s.rois.clear()), "rois"),
        (Box::new(|s| s.method = "optical-flow".into()), "method"),
        (Box::new(|s| s.particles = 10), "particles"),
        (Box::new(|s| s.particles = 10_000_000), "particles"),
        (Box::new(|s| s.edge_model = "nope".into()), "edge_model"),
        (Box::new(|s| s.max_modes = 0), "max_modes"),
        (
            Box::new(|s| s.bands = vec![band(1.0, 2.0, 5.0)[0].clone(); 9]),
            "bands",
        ),
        (
            Box::new(|s| {
                s.bands = band(1.0, 2.0, 5.0);
                s.magnification = Some(magnify::Options {
                    filter_order: 0,
                    ..magnify::Options::default()
                })
            }),
            "magnification.filter_order",
        ),
        (
            Box::new(|s| {
                s.filter = Some(FilterGiven {
                    params: FilterParams::default(),
                    particles: Some(2000),
                })
            }),
            "filter.particles",
        ),
        (
            Box::new(|s| {
                s.filter = Some(
                    FilterParams {
                        resample_below: 2.0,
                        ..FilterParams::default()
                    }
                    .into(),
                )
            }),
            "filter.resample_below",
        ),
        (
            Box::new(|s| {
                s.filter = Some(
                    FilterParams {
                        along_edge_pull: f32::NAN,
                        ..FilterParams::default()
                    }
                    .into(),
                )
            }),
            "filter.along_edge_pull",
        ),
        (
            Box::new(|s| {
                s.bands = band(1.0, 2.0, 5.0);
                s.magnification = Some(magnify::Options {
                    min_wavelength_px: f64::NAN,
                    ..magnify::Options::default()
                })
            }),
            "magnification.min_wavelength_px",
        ),
        (
            Box::new(|s| {
                s.method = "pme".into();
                s.pme = Some(PmeOptions {
                    wavelength_px: Some(1.0),
                    sigma_px: None,
                    ..PmeOptions::default()
                })
            }),
            "pme.wavelength_px",
        ),
        (
            Box::new(|s| {
                s.method = "template".into();
                s.template = Some(TemplateOptions { search_px: 0 })
            }),
            "template.search_px",
        ),
        (
            Box::new(|s| s.template = Some(TemplateOptions::default())),
            "template",
        ),
        (
            Box::new(|s| {
                s.bands = band(1.0, 2.0, 5.0);
                s.magnification = Some(magnify::Options {
                    sigma: -1.0,
                    ..magnify::Options::default()
                })
            }),
            "magnification.sigma",
        ),
        (
            Box::new(|s| {
                s.bands = band(1.0, 2.0, 5.0);
                s.preview = Some(PreviewSpec {
                    frames: Some(40),
                    ..PreviewSpec::default()
                })
            }),
            "preview.frames",
        ),
        (
            Box::new(|s| s.bands = band(0.0, 2.0, 5.0)),
            "bands[0].low_hz",
        ),
        (
            Box::new(|s| s.bands = band(3.0, 2.0, 5.0)),
            "bands[0].high_hz",
        ),
        // At 100 fps nothing at or above 50 Hz can be seen.
        (
            Box::new(|s| s.bands = band(3.0, 50.0, 5.0)),
            "bands[0].high_hz",
        ),
        (
            Box::new(|s| s.bands = band(3.0, 4.0, -1.0)),
            "bands[0].alpha",
        ),
        (
            Box::new(|s| {
                let r = s.rois[0].clone();
                s.rois.push(r)
            }),
            "rois[1].name",
        ),
        (
            Box::new(|s| {
                s.reference = Some(Reference {
                    series: vec![ReferenceSeries {
                        roi: "a".into(),
                        dx: Some(vec![0.0; 3]),
                        dy: None,
                    }],
                    mode_shapes: vec![],
                    cantilever: None,
                })
            }),
            "reference.series[0].dx",
        ),
        (Box::new(|s| s.spectrum.zero_pad = 3), "spectrum.zero_pad"),
        (
            Box::new(|s| {
                s.reference = Some(cantilever(serde_json::json!({ "positions_m": [0.1, 0.2] })))
            }),
            "reference.cantilever.positions_m",
        ),
        (
            Box::new(|s| {
                s.reference = Some(cantilever(serde_json::json!({ "positions_m": [2.0] })))
            }),
            "reference.cantilever.positions_m",
        ),
        (
            Box::new(|s| {
                s.reference = Some(cantilever(serde_json::json!({ "positions_px": [10.0] })))
            }),
            "reference.cantilever.metres_per_px",
        ),
        (
            Box::new(|s| {
                s.reference = Some(cantilever(serde_json::json!({
                    "positions_m": [0.5],
                    "section": { "shape": "rectangle", "width_m": 0.02, "height_m": -1.0 }
                })))
            }),
            "reference.cantilever.section",
        ),
        (
            Box::new(|s| {
                s.reference = Some(cantilever(
                    serde_json::json!({ "positions_m": [0.5], "elements": 0 }),
                ))
            }),
            "reference.cantilever.elements",
        ),
    ];
    for (change, field) in cases {
        let mut s = spec();
        change(&mut s);
        assert_eq!(parse(&s).unwrap_err().field, field);
    }
}
