//! PNG decoding/encoding into the core's image type, with errors naming the file.

use crate::error::DataError;
use grasp_core::RgbImage;
use std::path::Path;

pub fn load_rgb(path: &Path) -> Result<RgbImage, DataError> {
    let img = image::open(path).map_err(|e| DataError::file(path, format!("cannot decode image: {e}")))?;
    // into_rgb8: no copy when the file is RGB8 already (Cornell's are).
    let rgb = img.into_rgb8();
    let (w, h) = rgb.dimensions();
    Ok(RgbImage::from_raw(w as usize, h as usize, rgb.into_raw()).expect("decoder returned w*h*3 bytes"))
}

/// Decodes a PNG or JPEG held in memory (a frame that arrived over the network); the error
/// says what the bytes are not.
pub fn decode_rgb(bytes: &[u8], format: ImageFormat) -> Result<RgbImage, String> {
    let f = match format {
        ImageFormat::Png => image::ImageFormat::Png,
        ImageFormat::Jpeg => image::ImageFormat::Jpeg,
    };
    let img = image::load_from_memory_with_format(bytes, f).map_err(|e| format!("not a {format:?} image: {e}"))?;
    let rgb = img.into_rgb8();
    let (w, h) = rgb.dimensions();
    Ok(RgbImage::from_raw(w as usize, h as usize, rgb.into_raw()).expect("decoder returned w*h*3 bytes"))
}

/// The compressed image formats [`decode_rgb`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    Png,
    Jpeg,
}

pub fn save_png(img: &RgbImage, path: &Path) -> Result<(), DataError> {
    image::save_buffer_with_format(path, &img.data, img.width as u32, img.height as u32, image::ExtendedColorType::Rgb8, image::ImageFormat::Png)
        .map_err(|e| DataError::file(path, format!("cannot write PNG: {e}")))
}
