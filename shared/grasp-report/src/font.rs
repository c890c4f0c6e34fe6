//! The font plots are labelled with: a TrueType file of the system (none is shipped), found
//! once and registered with plotters as "sans-serif".

use std::path::PathBuf;
use std::sync::OnceLock;

/// Where Debian's fonts-dejavu-core and other common packages put a sans font.
const CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/freefont/FreeSans.ttf",
];

/// Finds and registers the font (`GRASP_FONT` names one explicitly). Errors say where it looked.
pub fn ensure() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let explicit = std::env::var_os("GRASP_FONT").map(PathBuf::from);
        let tried: Vec<PathBuf> = explicit.clone().into_iter().chain(CANDIDATES.iter().map(PathBuf::from)).collect();
        let path = tried.iter().find(|p| p.is_file()).ok_or_else(|| {
            format!(
                "no TrueType font for the plots' text (looked for {}); install fonts-dejavu-core or set GRASP_FONT=FILE.ttf",
                tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
            )
        })?;
        let bytes = std::fs::read(path).map_err(|e| format!("cannot read font {}: {e}", path.display()))?;
        // plotters keeps the font for the life of the process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, bytes)
            .map_err(|_| format!("{} is not a TrueType font plotters can read", path.display()))
    })
    .clone()
}
