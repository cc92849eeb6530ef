# The grasps found in one frame: RGB-D, or colour alone when depth is missing.

# Copied from the RGB image the grasps were found in.
std_msgs/Header header
# The network that produced them (resnet_grid, resnet_unimodal, resnet_multimodal, graspnet).
string model
# What the network was given: "rgbd" (colour and depth), or "rgb" (colour only: no depth image
# within the node's depth_timeout, or one without a valid pixel); then no rectangle has_pose.
string inputs
# Best first.
GraspRectangle[] rectangles
# The regions the network looked at, in image pixels.
sensor_msgs/RegionOfInterest[] proposals
