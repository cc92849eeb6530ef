//! Writing files atomically: a temporary file beside the target, renamed over it once complete, so a
//! crash or a full disk never leaves a half-written file behind; and finding the repository's own
//! files.

use image::codecs::png::PngEncoder;
use image::{EncodableLayout, ImageBuffer, PixelWithColorType};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// `relative` inside this repository: in the one `cargo run` / `cargo test` / `cargo bench` runs
/// in (its `CARGO_MANIFEST_DIR` at run time) where it exists there, else in the ROS install space
/// this binary was installed into (`share/grasp_detector`, see [`install_share_dir`]), else in
/// the checkout it was built from. Clones share one target folder, and cargo finds a binary
/// built in another (since deleted) clone fresh, so the compile-time path alone can name a folder
/// that is gone.
pub fn in_repository(relative: &str) -> std::path::PathBuf {
    let existing = |dir: Option<PathBuf>| dir.map(|d| d.join(relative)).filter(|p| p.exists());
    existing(std::env::var_os("CARGO_MANIFEST_DIR").map(PathBuf::from))
        .or_else(|| existing(install_share_dir()))
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(relative))
}

/// `<prefix>/share/grasp_detector` when this binary runs from `<prefix>/lib/grasp_detector/`, as
/// `colcon build` installs it (the folder holds the package's package.xml).
pub fn install_share_dir() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let lib_dir = exe.parent()?;
    if lib_dir.file_name()? != PACKAGE {
        return None;
    }
    let share = lib_dir.parent()?.parent()?.join("share").join(PACKAGE);
    share.join("package.xml").is_file().then_some(share)
}

/// The ROS package name.
const PACKAGE: &str = "grasp_detector";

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
    // The temporary file is private (0600); the result gets the permissions of the file it
    // replaces, or the usual 0644 of a new file, as a plain write would give it.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path).map_or(0o644, |m| m.permissions().mode() & 0o7777);
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(mode))?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn written_files_are_readable_like_plain_writes_and_keep_their_permissions() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        write_atomic(&path, |w| w.write_all(b"one")).unwrap();
        assert_eq!(mode(&path), 0o644);
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_atomic(&path, |w| w.write_all(b"two")).unwrap();
        assert_eq!(mode(&path), 0o600);
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
    }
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
