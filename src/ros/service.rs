//! The `~/detect` service (grasp_msgs/srv/DetectGrasps): one frame on demand through the node's
//! current model; a bad request gets `success: false` and the reason.

use super::convert;
use super::msgs::{DetectGraspsRequest, DetectGraspsResponse};
use super::outgoing::detections_msg;
use crate::detector::Detector;
use crate::frame::RgbdFrame;
use crate::proposals::Proposal;

/// Runs `detector` on the request's frame.
pub fn answer(detector: &Detector, model: &str, req: &DetectGraspsRequest) -> DetectGraspsResponse {
    match detect(detector, model, req) {
        Ok(detections) => DetectGraspsResponse {
            success: true,
            message: format!(
                "{} grasps ({})",
                detections.rectangles.len(),
                detections.inputs
            ),
            detections,
        },
        Err(message) => DetectGraspsResponse {
            success: false,
            message,
            ..Default::default()
        },
    }
}

fn detect(
    detector: &Detector,
    model: &str,
    req: &DetectGraspsRequest,
) -> Result<super::msgs::GraspDetections, String> {
    let (frame, crop) = request_frame(req)?;
    let (w, h) = frame.rgb.dimensions();
    let detections = detector.detect(&frame, crop);
    Ok(detections_msg(&detections, &req.rgb.header, model, w, h))
}

/// The frame of a request and its region of interest as a crop; a bad request gets the reason.
pub fn request_frame(req: &DetectGraspsRequest) -> Result<(RgbdFrame, Option<Proposal>), String> {
    let rgb = convert::rgb_from_msg(req.rgb.clone()).map_err(|e| format!("rgb: {e}"))?;
    let (w, h) = rgb.dimensions();
    let intrinsics = if req.camera_info.width == 0 {
        None
    } else {
        Some(
            convert::intrinsics_from_camera_info(&req.camera_info, w, h)
                .map_err(|e| e.to_string())?,
        )
    };
    let colour_only = req.depth.width == 0 && req.depth.height == 0 && req.depth.data.is_empty();
    let depth = (!colour_only)
        .then(|| convert::depth_from_msg(&req.depth).map_err(|e| format!("depth: {e}")))
        .transpose()?;
    let frame = RgbdFrame::new_or_rgb_only(rgb, depth, intrinsics).map_err(|e| e.to_string())?;
    let crop = match req.roi {
        r if r.width == 0 && r.height == 0 => None,
        r => {
            let inside = u64::from(r.x_offset) + u64::from(r.width) <= u64::from(w)
                && u64::from(r.y_offset) + u64::from(r.height) <= u64::from(h);
            if r.width == 0 || r.height == 0 || !inside {
                return Err(format!(
                    "roi ({}, {}) {}x{} is empty or leaves the {w}x{h} image",
                    r.x_offset, r.y_offset, r.width, r.height
                ));
            }
            Some(Proposal {
                center: [
                    f64::from(r.x_offset) + f64::from(r.width) / 2.0,
                    f64::from(r.y_offset) + f64::from(r.height) / 2.0,
                ],
                size: f64::from(r.width.max(r.height)),
            })
        }
    };
    Ok((frame, crop))
}
