//! One band's magnification of one ROI as the chunks of frames go by, and its preview
//! strip.

use super::Observer;
use super::layout::{Layout, Window, crop_into};
use crate::ingest::GrayImage;
use crate::job::Job;
use crate::magnify::Magnifier;

/// One band's magnification of one ROI as the frames go by, and the preview it keeps.
pub(super) struct Magnified {
    pub(super) band: u32,
    pub(super) roi: usize,
    pub(super) magnifier: Magnifier,
    pub(super) region: Vec<f32>,
    pub(super) out: Vec<f32>,
    pub(super) original: Vec<Vec<f32>>,
    pub(super) magnified: Vec<Vec<f32>>,
}

/// Magnifies `frames` (frame indices from `start`) for one band and ROI, returning the
/// magnified canvases, frame after frame.
pub(super) fn magnify_chunk(
    m: &mut Magnified,
    job: &Job,
    layout: &Layout,
    frames: &[GrayImage],
    start: usize,
    observer: &dyn Observer,
) -> Vec<f32> {
    let (rh, rw, top, left) = layout.region();
    let w = &layout.windows[m.roi];
    let window = Window {
        x0: w.x0 - left as i64,
        y0: w.y0 - top as i64,
    };
    let (ch, cw) = (layout.canvas_h, layout.canvas_w);
    let mut canvases = Vec::with_capacity(frames.len() * ch * cw);
    for (f, frame) in frames.iter().enumerate() {
        if observer.cancelled() {
            break;
        }
        m.region.clear();
        crop_into(frame, &window, rh, rw, &mut m.region);
        m.magnifier.push(&m.region, &mut m.out);
        let at = canvases.len();
        for y in 0..ch {
            let row = &m.out[(top + y) * rw + left..(top + y) * rw + left + cw];
            canvases.extend(row.iter().map(|v| v.clamp(0.0, 255.0)));
        }
        if job.bands[m.band as usize]
            .preview_frames
            .contains(&(start + f))
        {
            let mut original = Vec::with_capacity(ch * cw);
            for y in 0..ch {
                original.extend_from_slice(
                    &m.region[(top + y) * rw + left..(top + y) * rw + left + cw],
                );
            }
            m.original.push(original);
            m.magnified.push(canvases[at..].to_vec());
        }
    }
    canvases
}

/// The preview strip as PNG: originals above, magnified below, 2 px gaps.
pub(super) fn preview_png(m: &Magnified, ch: usize, cw: usize) -> Vec<u8> {
    let n = m.original.len().max(1);
    let gap = 2;
    let (w, h) = (n * cw + (n - 1) * gap, 2 * ch + gap);
    let mut img = image::GrayImage::from_pixel(w as u32, h as u32, image::Luma([128]));
    for (k, (o, g)) in m.original.iter().zip(&m.magnified).enumerate() {
        for (row0, plane) in [(0, o), (ch + gap, g)] {
            for y in 0..ch {
                for x in 0..cw {
                    let v = plane[y * cw + x].round().clamp(0.0, 255.0) as u8;
                    img.put_pixel(
                        (k * (cw + gap) + x) as u32,
                        (row0 + y) as u32,
                        image::Luma([v]),
                    );
                }
            }
        }
    }
    let mut png = Vec::new();
    image::DynamicImage::ImageLuma8(img)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("encoding a PNG in memory does not fail");
    png
}
