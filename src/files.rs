//! Writing files atomically: a temporary file beside the target, renamed over it once complete, so a
//! crash or a full disk never leaves a half-written file behind.

use image::codecs::png::PngEncoder;
use image::{EncodableLayout, ImageBuffer, PixelWithColorType};
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// Writes `path` atomically with whatever `write` puts into the buffered writer.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<&mut std::fs::File>) -> io::Result<()>,
) -> io::Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    {
        let mut w = BufWriter::new(tmp.as_file_mut());
        write(&mut w)?;
        w.flush()?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// Writes a PNG atomically.
pub fn save_png_atomic<P>(image: &ImageBuffer<P, Vec<P::Subpixel>>, path: &Path) -> io::Result<()>
where
    P: PixelWithColorType,
    [P::Subpixel]: EncodableLayout,
{
    write_atomic(path, |w| {
        image
            .write_with_encoder(PngEncoder::new(w))
            .map_err(io::Error::other)
    })
}
