//! 8-bit RGB images: PNG and animated PNG files, side-by-side panels, labels.

use crate::font;
use crate::RenderError;
use powder_io::write_atomic_with;
use std::path::Path;

/// An sRGB image, rows top to bottom, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// Height of the band at the top left that `draw_label` may touch, pixels.
pub const LABEL_BAND: usize = 6 + 2 * font::ROWS + 4;

impl Image {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            rgb: vec![0; width * height * 3],
        }
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    pub fn set(&mut self, x: usize, y: usize, c: [u8; 3]) {
        let i = (y * self.width + x) * 3;
        self.rgb[i..i + 3].copy_from_slice(&c);
    }

    /// The images left to right, top-aligned, on black where one is shorter.
    pub fn side_by_side(panels: &[Image]) -> Image {
        let width = panels.iter().map(|p| p.width).sum();
        let height = panels.iter().map(|p| p.height).max().unwrap_or(0);
        let mut out = Image::new(width, height);
        let mut x0 = 0;
        for p in panels {
            for y in 0..p.height {
                let src = &p.rgb[y * p.width * 3..(y + 1) * p.width * 3];
                let at = (y * width + x0) * 3;
                out.rgb[at..at + src.len()].copy_from_slice(src);
            }
            x0 += p.width;
        }
        out
    }

    /// White text at the top left, on a darkened plate so that it reads on sky and sand
    /// alike: twice the font size, or the font's own below 480 pixels across. Stays
    /// inside `LABEL_BAND`.
    pub fn draw_label(&mut self, text: &str) {
        let scale = if self.width >= 480 { 2 } else { 1 };
        let (x0, y0, pad) = (2 + 3 * scale, 2 + 2 * scale, 2 * scale);
        let chars: Vec<char> = text.chars().collect();
        let w = (x0 + chars.len() * font::ADVANCE * scale + pad - scale).min(self.width);
        let h = (y0 + font::ROWS * scale + pad).min(self.height);
        for y in y0 - pad..h {
            for x in x0 - pad..w {
                let (fx, fy) = ((x as isize - x0 as isize), (y as isize - y0 as isize));
                let on = fx >= 0 && fy >= 0 && {
                    let (fx, fy) = (fx as usize / scale, fy as usize / scale);
                    chars
                        .get(fx / font::ADVANCE)
                        .is_some_and(|&c| font::lit(c, fx % font::ADVANCE, fy))
                };
                let c = if on {
                    [255, 255, 255]
                } else {
                    self.pixel(x, y).map(|v| (v as u16 * 2 / 5) as u8)
                };
                self.set(x, y, c);
            }
        }
    }

    /// PNG bytes; the same image always gives the same bytes.
    pub fn encode_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Balanced);
        enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        let mut w = enc.write_header()?;
        w.write_image_data(&self.rgb)?;
        w.finish()?;
        Ok(out)
    }

    /// Writes the PNG atomically.
    pub fn write_png(&self, path: &Path) -> Result<(), RenderError> {
        let bytes = self
            .encode_png()
            .map_err(|e| RenderError::Encode(path.to_owned(), e.to_string()))?;
        write_atomic_with(path, |w| w.write_all(&bytes)).map_err(RenderError::Io)
    }

    /// Reads an 8-bit RGB or RGBA PNG (the first frame of an animation).
    pub fn read_png(path: &Path) -> Result<Image, RenderError> {
        let bad = |e: String| RenderError::Decode(path.to_owned(), e);
        let file = std::fs::File::open(path)
            .map_err(|e| RenderError::Io(powder_io::IoError::new("open", path, e)))?;
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .map_err(|e| bad(e.to_string()))?;
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| bad("image too large".into()))?;
        let mut buf = vec![0; size];
        let info = reader
            .next_frame(&mut buf)
            .map_err(|e| bad(e.to_string()))?;
        if info.bit_depth != png::BitDepth::Eight {
            return Err(bad("not 8 bits per channel".into()));
        }
        let (w, h) = (info.width as usize, info.height as usize);
        let rgb = match info.color_type {
            png::ColorType::Rgb => buf[..w * h * 3].to_vec(),
            png::ColorType::Rgba => buf[..w * h * 4]
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            other => return Err(bad(format!("colour type {other:?}, not RGB"))),
        };
        Ok(Image {
            width: w,
            height: h,
            rgb,
        })
    }
}

/// Writes `frames` (all the same size) as one animated PNG that loops forever, each frame
/// shown for `1 / fps` s. `frames` yields them one at a time so that a long run never
/// holds every frame in memory.
pub fn write_apng(
    path: &Path,
    count: usize,
    fps: f32,
    mut frames: impl FnMut(usize) -> Result<Image, RenderError>,
) -> Result<(), RenderError> {
    if count == 0 {
        return Ok(());
    }
    let first = frames(0)?;
    let (w, h) = (first.width, first.height);
    // APNG delays are a fraction of u16s; milliseconds keep 29.97 fps close.
    let delay_ms = (1000.0 / fps.max(0.01)).round().clamp(1.0, 65535.0) as u16;
    let mut failure = None;
    let result = write_atomic_with(path, |out| {
        let enc_err = |e: png::EncodingError| std::io::Error::other(e.to_string());
        let mut enc = png::Encoder::new(out, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Balanced);
        enc.set_animated(count as u32, 0).map_err(enc_err)?;
        enc.set_frame_delay(delay_ms, 1000).map_err(enc_err)?;
        let mut writer = enc.write_header().map_err(enc_err)?;
        writer.write_image_data(&first.rgb).map_err(enc_err)?;
        for i in 1..count {
            let img = match frames(i) {
                Ok(img) if img.width == w && img.height == h => img,
                Ok(img) => {
                    failure = Some(RenderError::Encode(
                        path.to_owned(),
                        format!(
                            "frame {} is {}x{}, the first is {w}x{h}",
                            i + 1,
                            img.width,
                            img.height
                        ),
                    ));
                    return Err(std::io::Error::other("frame size"));
                }
                Err(e) => {
                    failure = Some(e);
                    return Err(std::io::Error::other("frame"));
                }
            };
            writer.write_image_data(&img.rgb).map_err(enc_err)?;
        }
        writer.finish().map_err(enc_err)
    });
    match (failure, result) {
        (Some(e), _) => Err(e),
        (None, r) => r.map_err(RenderError::Io),
    }
}
