# One oriented grasp rectangle in image pixels of the RGB frame.

# Centre, pixels (x to the right, y down).
float64 x
float64 y
# Gripper opening: the side along the closing direction, pixels.
float64 width
# Plate length: the side across the closing direction, pixels.
float64 height
# Angle of the opening direction from the image x axis towards +y, radians in (-pi/2, pi/2].
float64 angle
# Network confidence, higher is better.
float32 score
# Index into GraspDetections.proposals of the region this grasp came from.
uint32 proposal_index

# The grasp in 3D, valid only when has_pose is true (camera intrinsics and depth at the centre).
bool has_pose
# In the camera's optical frame (z forward, x right, y down): position of the grasp centre and the
# rotation about the optical axis by the grasp angle.
geometry_msgs/Pose pose
# Gripper opening and plate length in metres at the grasp's depth.
float64 opening_m
float64 plate_m
