//! Synthetic Cornell-layout data: plain light background, dark and coloured bar/ellipse objects,
//! positive rectangles across each object's short axis and negatives along its long axis or
//! off the object. Written in the real layout (CRLF, trailing spaces, `backgrounds/`,
//! `meta/cgd_objects.txt`, depth `pcdNNNNd.tiff`) so every loader path is exercised without external data.

use crate::error::DataError;
use crate::image_io::save_png;
use crate::rect_file::format_rectangles;
use grasp_core::rng::Rng;
use grasp_core::{Grasp, Rectangle, RgbImage};
use std::f64::consts::FRAC_PI_2;
use std::path::Path;

pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;
const BACKGROUND: [u8; 3] = [214, 210, 202];
const BACKGROUND_ID: &str = "pcdb_0001";

#[derive(Debug, Clone)]
pub struct SyntheticSpec {
    pub images: usize,
    /// Distinct object instances (each is shown in several poses).
    pub objects: usize,
    pub seed: u64,
    /// First image number (pcdNNNN).
    pub first_number: u32,
}

impl Default for SyntheticSpec {
    fn default() -> Self {
        Self { images: 24, objects: 8, seed: 1, first_number: 100 }
    }
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Bar,
    Ellipse,
}

#[derive(Debug, Clone, Copy)]
struct Object {
    shape: Shape,
    length: f64,
    width: f64,
    colour: [u8; 3],
}

/// Writes the dataset into `dir` (created if missing).
pub fn generate(dir: &Path, spec: &SyntheticSpec) -> Result<(), DataError> {
    if spec.objects == 0 || spec.images == 0 {
        return Err(DataError::file(dir, "synthetic spec needs at least one image and one object"));
    }
    for sub in ["", "backgrounds", "meta"] {
        let p = dir.join(sub);
        std::fs::create_dir_all(&p).map_err(|e| DataError::io(&p, e))?;
    }
    let mut rng = Rng::new(spec.seed);
    let palette: [[u8; 3]; 6] = [[35, 35, 40], [170, 30, 30], [30, 60, 160], [30, 120, 50], [90, 60, 30], [200, 140, 20]];
    let objects: Vec<Object> = (0..spec.objects)
        .map(|i| Object {
            shape: if rng.f64() < 0.5 { Shape::Bar } else { Shape::Ellipse },
            length: rng.range(110.0, 210.0),
            width: rng.range(28.0, 55.0),
            colour: palette[i % palette.len()],
        })
        .collect();
    save_png(&RgbImage::filled(WIDTH, HEIGHT, BACKGROUND), &dir.join("backgrounds/pcdb0001r.png"))?;
    let mut meta = String::new();
    for i in 0..spec.images {
        let number = spec.first_number + i as u32;
        let obj_index = i % spec.objects;
        let obj = objects[obj_index];
        let centre = (320.0 + rng.range(-50.0, 50.0), 240.0 + rng.range(-40.0, 40.0));
        let angle = rng.range(-FRAC_PI_2, FRAC_PI_2);
        let (img, depth) = render(&obj, centre, angle, &mut rng);
        let (pos, neg) = rectangles(&obj, centre, angle, &mut rng);
        let id = format!("pcd{number:04}");
        save_png(&img, &dir.join(format!("{id}r.png")))?;
        crate::depth::write_depth(&dir.join(format!("{id}d.tiff")), &depth)?;
        write(&dir.join(format!("{id}cpos.txt")), &format_rectangles(&pos))?;
        write(&dir.join(format!("{id}cneg.txt")), &format_rectangles(&neg))?;
        for _ in 0..pos.len() + neg.len() {
            meta.push_str(&format!("{number:04} {} Synthetic_{} {BACKGROUND_ID}\n", obj_index + 1, obj_index + 1));
        }
    }
    write(&dir.join("meta/cgd_objects.txt"), &meta)
}

fn write(path: &Path, text: &str) -> Result<(), DataError> {
    std::fs::write(path, text).map_err(|e| DataError::io(path, e))
}

/// Object axes in (column, row) space: `angle` is counter-clockwise as displayed.
fn axes(angle: f64) -> ((f64, f64), (f64, f64)) {
    ((angle.cos(), -angle.sin()), (angle.sin(), angle.cos()))
}

/// Table depth and object height of the synthetic depth maps (metres).
const TABLE_DEPTH: f32 = 0.7;
const OBJECT_HEIGHT: f32 = 0.04;

/// The image and its registered depth map (the object is a slab standing out of the table).
fn render(obj: &Object, (cx, cy): (f64, f64), angle: f64, rng: &mut Rng) -> (RgbImage, grasp_core::DepthMap) {
    let mut img = RgbImage::filled(WIDTH, HEIGHT, BACKGROUND);
    let mut depth = grasp_core::DepthMap { width: WIDTH, height: HEIGHT, data: vec![TABLE_DEPTH; WIDTH * HEIGHT] };
    // Mild deterministic texture on the table so thresholds are exercised.
    for v in img.data.iter_mut() {
        *v = (i32::from(*v) + (rng.below(7) as i32 - 3)).clamp(0, 255) as u8;
    }
    let ((ax, ay), (bx, by)) = axes(angle);
    let (hl, hw) = (obj.length / 2.0, obj.width / 2.0);
    let r = hl.hypot(hw).ceil() as isize + 1;
    for y in (cy as isize - r).max(0)..(cy as isize + r).min(HEIGHT as isize) {
        for x in (cx as isize - r).max(0)..(cx as isize + r).min(WIDTH as isize) {
            let (dx, dy) = (x as f64 - cx, y as f64 - cy);
            let (u, v) = (dx * ax + dy * ay, dx * bx + dy * by);
            let inside = match obj.shape {
                Shape::Bar => u.abs() <= hl && v.abs() <= hw,
                Shape::Ellipse => (u / hl).powi(2) + (v / hw).powi(2) <= 1.0,
            };
            if inside {
                // A darker band along the long axis gives the object some structure.
                let shade = if v.abs() < hw * 0.25 { 0.8 } else { 1.0 };
                let c = obj.colour.map(|c| (f64::from(c) * shade) as u8);
                img.put(x as usize, y as usize, c);
                depth.data[y as usize * WIDTH + x as usize] = TABLE_DEPTH - OBJECT_HEIGHT;
            }
        }
    }
    (img, depth)
}

fn rectangles(obj: &Object, (cx, cy): (f64, f64), angle: f64, rng: &mut Rng) -> (Vec<Rectangle>, Vec<Rectangle>) {
    let ((ax, ay), _) = axes(angle);
    let hl = obj.length / 2.0;
    // Ellipses are narrow near their tips: keep grasps to the middle part.
    let reach = match obj.shape {
        Shape::Bar => 0.6,
        Shape::Ellipse => 0.35,
    };
    let n_pos = 3 + rng.below(3);
    let pos = (0..n_pos)
        .map(|_| {
            let t = rng.range(-reach, reach) * hl;
            let g = Grasp::new(
                cx + t * ax,
                cy + t * ay,
                grasp_core::wrap_angle(angle + FRAC_PI_2 + rng.range(-0.1, 0.1)),
                rng.range(18.0, 28.0),
                obj.width + rng.range(15.0, 30.0),
            );
            g.rectangle()
        })
        .collect();
    let neg = (0..3)
        .map(|k| {
            let g = if k == 0 {
                // Along the long axis: the gripper cannot span the object this way.
                Grasp::new(cx, cy, grasp_core::wrap_angle(angle), 22.0, obj.width + 25.0)
            } else {
                // Next to the object, on the table.
                let side = if k == 1 { 1.0 } else { -1.0 };
                let (bx, by) = (angle.sin(), angle.cos());
                let off = obj.width + 40.0;
                Grasp::new(cx + side * off * bx, cy + side * off * by, grasp_core::wrap_angle(angle + FRAC_PI_2), 22.0, 50.0)
            };
            g.rectangle()
        })
        .collect();
    (pos, neg)
}
