//! The reports of runs and sweeps (`grasp report`): [`report::build`] reads a run's or a
//! sweep's files and writes its page ([`run_page`], [`sweep_page`]). The pictures are rendered
//! into `grasp_core::RgbImage`s: plots (`plot`), images annotated with labels and predictions
//! and zoomed to the object (`annotate`), and the HTML page that shows them (`html`). Text needs
//! a TrueType font from the system (`font`).

pub mod annotate;
pub mod draw;
pub mod font;
pub mod html;
pub mod page;
pub mod plot;
pub mod report;
pub mod run_page;
pub mod sweep_page;
