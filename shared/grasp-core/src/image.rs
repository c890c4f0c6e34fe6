//! Minimal in-memory images (interleaved RGB8 and gray8). Decoding lives in grasp-data; these
//! types are what the core and the wire format agree on.

#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    /// Row-major, interleaved R, G, B.
    pub data: Vec<u8>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0; width * height * 3] }
    }

    /// Bytes of a `width` x `height` image; `None` when the product overflows (sizes from a
    /// peer's header are refused, not wrapped: on 64 bits `u32::MAX^2 * 3` overflows).
    pub fn byte_len(width: usize, height: usize) -> Option<usize> {
        width.checked_mul(height)?.checked_mul(3)
    }

    /// Wraps a buffer; `None` when its length is not [`RgbImage::byte_len`].
    pub fn from_raw(width: usize, height: usize, data: Vec<u8>) -> Option<Self> {
        (Some(data.len()) == Self::byte_len(width, height)).then_some(Self { width, height, data })
    }

    pub fn filled(width: usize, height: usize, rgb: [u8; 3]) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&rgb);
        }
        Self { width, height, data }
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    #[inline]
    pub fn put(&mut self, x: usize, y: usize, rgb: [u8; 3]) {
        let i = (y * self.width + x) * 3;
        self.data[i..i + 3].copy_from_slice(&rgb);
    }

    /// Bilinear sample at pixel-centre coordinates (pixel (i, j) has its centre at (i, j));
    /// samples outside the image read as zero (black), which is what the patch padding needs.
    #[inline]
    pub fn bilinear(&self, x: f64, y: f64) -> [f32; 3] {
        let x0 = x.floor();
        let y0 = y.floor();
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let (xi, yi) = (x0 as isize, y0 as isize);
        let mut acc = [0f32; 3];
        let taps = [(0, 0, (1.0 - fx) * (1.0 - fy)), (1, 0, fx * (1.0 - fy)), (0, 1, (1.0 - fx) * fy), (1, 1, fx * fy)];
        for (dx, dy, wgt) in taps {
            if wgt == 0.0 {
                continue;
            }
            let (px, py) = (xi + dx, yi + dy);
            if px < 0 || py < 0 || px as usize >= self.width || py as usize >= self.height {
                continue;
            }
            let i = (py as usize * self.width + px as usize) * 3;
            for (a, &v) in acc.iter_mut().zip(&self.data[i..i + 3]) {
                *a += wgt * f32::from(v);
            }
        }
        acc
    }

    /// ITU-R 601 luma.
    pub fn to_gray(&self) -> GrayImage {
        let data =
            self.data.chunks_exact(3).map(|p| ((299 * u32::from(p[0]) + 587 * u32::from(p[1]) + 114 * u32::from(p[2]) + 500) / 1000) as u8).collect();
        GrayImage { width: self.width, height: self.height, data }
    }
}

impl GrayImage {
    /// 256-bin histogram.
    pub fn histogram(&self) -> [u32; 256] {
        let mut h = [0u32; 256];
        for &v in &self.data {
            h[v as usize] += 1;
        }
        h
    }
}
