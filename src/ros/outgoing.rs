//! The messages the node publishes, built from one frame's Detections: GraspDetections, the
//! affordance mask, the best grasp's pose and the overlay picture.

use super::msgs::{
    GraspDetections, GraspRectangle, Header, Image, Point, Pose, PoseStamped, Quaternion,
    RegionOfInterest,
};
use crate::detector::{Detections, Grasp};
use crate::overlay::{draw_rect, RectStyle};
use image::{GrayImage, RgbImage};
use serde_bytes::ByteBuf;

fn rectangle_msg(g: &Grasp) -> GraspRectangle {
    let r = &g.rect;
    let mut msg = GraspRectangle {
        x: r.x,
        y: r.y,
        width: r.width,
        height: r.height,
        angle: r.angle,
        score: g.score,
        proposal_index: g.proposal as u32,
        ..Default::default()
    };
    if let Some(p) = &g.pose {
        msg.has_pose = true;
        msg.pose = pose_msg(p);
        msg.opening_m = p.opening_m;
        msg.plate_m = p.plate_m;
    }
    msg
}

fn pose_msg(p: &crate::frame::GraspPose) -> Pose {
    let [x, y, z] = p.position;
    let [qx, qy, qz, qw] = p.orientation;
    Pose {
        position: Point { x, y, z },
        orientation: Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        },
    }
}

/// The detections message of one frame, `header` copied from its RGB image.
pub fn detections_msg(
    d: &Detections,
    header: &Header,
    model: &str,
    w: u32,
    h: u32,
) -> GraspDetections {
    GraspDetections {
        header: header.clone(),
        model: model.into(),
        inputs: d.inputs.name().into(),
        rectangles: d.grasps.iter().map(rectangle_msg).collect(),
        proposals: d
            .proposals
            .iter()
            .map(|p| {
                let (x, y, width, height) = p.bounds(w, h);
                RegionOfInterest {
                    x_offset: x,
                    y_offset: y,
                    width,
                    height,
                    do_rectify: false,
                }
            })
            .collect(),
    }
}

/// The best grasp's pose, when it has one.
pub fn best_pose_msg(d: &Detections, header: &Header) -> Option<PoseStamped> {
    let p = d.grasps.first()?.pose.as_ref()?;
    Some(PoseStamped {
        header: header.clone(),
        pose: pose_msg(p),
    })
}

/// A mono8 image message.
pub fn mono8_msg(img: GrayImage, header: &Header) -> Image {
    Image {
        header: header.clone(),
        height: img.height(),
        width: img.width(),
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: img.width(),
        data: ByteBuf::from(img.into_raw()),
    }
}

/// The frame with its grasps drawn (best in the positive style), as rgb8.
pub fn overlay_msg(rgb: &RgbImage, d: &Detections, header: &Header) -> Image {
    let mut img = rgb.clone();
    for g in d.grasps.iter().skip(1).rev() {
        draw_rect(&mut img, &g.rect, RectStyle::NEGATIVE);
    }
    if let Some(g) = d.grasps.first() {
        draw_rect(&mut img, &g.rect, RectStyle::POSITIVE);
    }
    Image {
        header: header.clone(),
        height: img.height(),
        width: img.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: img.width() * 3,
        data: ByteBuf::from(img.into_raw()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detections_say_which_inputs_were_used_and_colour_only_has_no_pose() {
        use crate::detector::{Inputs, StageTimes};
        use crate::geometry::GraspRect;
        let grasp = Grasp {
            rect: GraspRect::new(30.0, 20.0, 10.0, 5.0, 0.25),
            score: 0.9,
            proposal: 0,
            pose: None,
        };
        for inputs in [Inputs::Rgbd, Inputs::Rgb] {
            let d = Detections {
                grasps: vec![grasp.clone()],
                proposals: vec![],
                affordance: GrayImage::new(64, 48),
                inputs,
                times: StageTimes::default(),
            };
            let msg = detections_msg(&d, &Header::default(), "resnet_grid", 64, 48);
            assert_eq!(msg.inputs, inputs.name());
            let r = &msg.rectangles[0];
            assert!(!r.has_pose && r.opening_m == 0.0 && r.plate_m == 0.0);
            assert_eq!(r.pose, Pose::default());
            assert!(best_pose_msg(&d, &Header::default()).is_none());
        }
    }
}
