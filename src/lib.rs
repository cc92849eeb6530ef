//! grasp_detector: oriented grasp rectangles from RGB-D frames.
//!
//! The rooms follow one path per frame (see `ARCHITECTURE.md`): `geometry` knows rectangles and the
//! metric, `frame` the RGB-D frame, `data` reads and writes data sets, `preprocess` turns frames into
//! network inputs, `proposals` finds the crops, `models` and `decode` run and read the networks,
//! `refine` checks openings against the object in depth (or colour), `detector` joins them, `train` and `eval` learn and measure, `ros` is the ROS 2 node, `overlay`
//! draws results.

pub mod data;
pub mod decode;
pub mod detector;
pub mod eval;
pub mod files;
pub mod frame;
#[doc(hidden)]
pub mod fuzzing;
pub mod geometry;
pub mod models;
pub mod names;
pub mod overlay;
pub mod preprocess;
pub mod proposals;
pub mod refine;
pub mod ros;
#[cfg(test)]
mod test_noise;
pub mod train;
pub mod tta;
