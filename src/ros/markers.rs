//! RViz markers of the grasps: each grasp with a 3D pose drawn as a parallel gripper (two fingers
//! and a palm, as wide open as the grasp), coloured by score, in the camera's optical frame.

use super::msgs::{ColorRGBA, Header, Marker, MarkerArray, Point, Pose, Quaternion, Vector3};
use crate::detector::Detections;
use crate::frame::GraspPose;
use nalgebra::{UnitQuaternion, Vector3 as NVector3};

/// Marker namespace of the grippers.
pub const NAMESPACE: &str = "grasps";
/// Finger length along the approach (the optical axis), metres.
const FINGER_LENGTH: f64 = 0.05;
/// Finger and palm thickness, metres.
const THICKNESS: f64 = 0.008;
/// How far the fingertips reach past the grasped surface point, metres.
const REACH: f64 = 0.01;
/// Markers per gripper: two fingers and a palm.
pub const PARTS: usize = 3;

/// A DELETEALL, then one gripper per grasp that has a pose (best first, the best opaque).
pub fn gripper_markers(d: &Detections, header: &Header) -> MarkerArray {
    let mut markers = vec![Marker {
        header: header.clone(),
        ns: NAMESPACE.into(),
        action: Marker::DELETEALL,
        ..Default::default()
    }];
    for (rank, (g, pose)) in d
        .grasps
        .iter()
        .filter_map(|g| g.pose.as_ref().map(|p| (g, p)))
        .enumerate()
    {
        let colour = score_colour(g.score, if rank == 0 { 1.0 } else { 0.5 });
        for (part, (offset, size)) in gripper_parts(pose).into_iter().enumerate() {
            markers.push(Marker {
                header: header.clone(),
                ns: NAMESPACE.into(),
                id: (rank * PARTS + part) as i32,
                r#type: Marker::CUBE,
                action: Marker::ADD,
                pose: placed(pose, offset),
                scale: size,
                color: colour,
                ..Default::default()
            });
        }
    }
    MarkerArray { markers }
}

/// (centre in the gripper's frame, size) of the two fingers and the palm. The gripper's x axis
/// runs along the opening, z along the optical axis (away from the camera).
fn gripper_parts(pose: &GraspPose) -> [([f64; 3], Vector3); PARTS] {
    let half = pose.opening_m.max(0.0) / 2.0 + THICKNESS / 2.0;
    let depth = pose.plate_m.clamp(THICKNESS, 0.1);
    let finger_z = REACH - FINGER_LENGTH / 2.0;
    let finger = Vector3 {
        x: THICKNESS,
        y: depth,
        z: FINGER_LENGTH,
    };
    let palm = Vector3 {
        x: 2.0 * half + THICKNESS,
        y: depth,
        z: THICKNESS,
    };
    [
        ([-half, 0.0, finger_z], finger),
        ([half, 0.0, finger_z], finger),
        ([0.0, 0.0, REACH - FINGER_LENGTH - THICKNESS / 2.0], palm),
    ]
}

/// The grasp's pose moved by `offset`, given in the grasp's own frame.
fn placed(pose: &GraspPose, offset: [f64; 3]) -> Pose {
    let [qx, qy, qz, qw] = pose.orientation;
    let turn = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz));
    let at = NVector3::from(pose.position) + turn * NVector3::from(offset);
    Pose {
        position: Point {
            x: at.x,
            y: at.y,
            z: at.z,
        },
        orientation: Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        },
    }
}

/// Red (score 0) through yellow to green (score 1 and above).
fn score_colour(score: f32, alpha: f32) -> ColorRGBA {
    let s = score.clamp(0.0, 1.0);
    ColorRGBA {
        r: (2.0 * (1.0 - s)).min(1.0),
        g: (2.0 * s).min(1.0),
        b: 0.1,
        a: alpha,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::{Grasp, Inputs, StageTimes};
    use crate::geometry::GraspRect;
    use image::GrayImage;

    fn grasp(score: f32, pose: Option<GraspPose>) -> Grasp {
        Grasp {
            rect: GraspRect::new(100.0, 100.0, 40.0, 20.0, 0.0),
            score,
            proposal: 0,
            pose,
        }
    }

    fn pose_turned(angle: f64, opening_m: f64) -> GraspPose {
        GraspPose {
            position: [0.1, -0.05, 0.8],
            orientation: [0.0, 0.0, (angle / 2.0).sin(), (angle / 2.0).cos()],
            opening_m,
            plate_m: 0.02,
        }
    }

    fn detections(grasps: Vec<Grasp>) -> Detections {
        Detections {
            grasps,
            proposals: vec![],
            affordance: GrayImage::new(1, 1),
            inputs: Inputs::Rgbd,
            times: StageTimes::default(),
        }
    }

    #[test]
    fn fingers_stand_an_opening_apart_along_the_grasp() {
        let angle = 30f64.to_radians();
        let d = detections(vec![
            grasp(0.9, Some(pose_turned(angle, 0.06))),
            grasp(0.5, None),
            grasp(0.2, Some(pose_turned(0.0, 0.04))),
        ]);
        let header = Header {
            frame_id: "camera_color_optical_frame".into(),
            ..Default::default()
        };
        let m = gripper_markers(&d, &header).markers;
        // DELETEALL, then 3 parts for each of the two grasps with a pose.
        assert_eq!(m.len(), 1 + 2 * PARTS);
        assert_eq!(m[0].action, Marker::DELETEALL);
        assert!(m.iter().all(|k| k.header.frame_id == header.frame_id));
        let ids: Vec<i32> = m[1..].iter().map(|k| k.id).collect();
        assert_eq!(ids, (0..6).collect::<Vec<_>>());
        let (a, b) = (&m[1].pose.position, &m[2].pose.position);
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        // Finger centres: the opening plus one thickness apart, along the grasp's direction.
        let gap = (dx * dx + dy * dy).sqrt();
        assert!((gap - (0.06 + THICKNESS)).abs() < 1e-9, "{gap}");
        assert!((dy.atan2(dx) - angle).abs() < 1e-9);
        // The palm sits behind the fingers, towards the camera.
        assert!(m[3].pose.position.z < a.z);
        // The best grasp is opaque and greener than the weaker one.
        assert_eq!(m[1].color.a, 1.0);
        assert!(m[4].color.a < 1.0 && m[4].color.g < m[1].color.g);
    }

    #[test]
    fn no_pose_no_gripper() {
        let m = gripper_markers(&detections(vec![grasp(0.9, None)]), &Header::default());
        assert_eq!(m.markers.len(), 1);
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
    }
}
