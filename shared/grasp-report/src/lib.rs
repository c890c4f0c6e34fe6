//! Pictures of runs and sweeps, rendered into `grasp_core::RgbImage`s (the caller writes
//! them): plots (`plot`), images annotated with labels and predictions and zoomed to the object
//! (`annotate`), and the HTML page that shows them (`html`). Text needs a TrueType font from the
//! system (`font`).

pub mod annotate;
pub mod draw;
pub mod font;
pub mod html;
pub mod plot;
