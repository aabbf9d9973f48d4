# Pose of the N bones of an armature: positions in mm, orientations as unit quaternions (x, y, z, w),
# in the robot base frame header.frame_id (or in the parent bone frame if relative_to_parent).
# header.stamp: acquisition time of the source sample.
std_msgs/Header header
int32 NO_PARENT=-1
string[] bone_names                 # N bone names
int32[] parent_indices              # N indices into bone_names, NO_PARENT (-1) for the root
bool relative_to_parent             # false: poses in the robot base frame; true: in the parent bone frame
float64[] positions_mm              # N*3 bone head positions, row-major
float64[] orientations_xyzw         # N*4 unit quaternions, row-major
string[] parameter_names            # layout of parameters, e.g. "bone_01.x_mm", "bone_01.rz_rad"
float64[] parameters                # packed full pose, one value per parameter name
uint32[] free_parameter_indices     # indices into parameters of the free parameters
