# The grasps found in one RGB-D frame.

# Copied from the RGB image the grasps were found in.
std_msgs/Header header
# The network that produced them (resnet_grid, resnet_unimodal, resnet_multimodal, graspnet).
string model
# Best first.
GraspRectangle[] rectangles
# The regions the network looked at, in image pixels.
sensor_msgs/RegionOfInterest[] proposals
