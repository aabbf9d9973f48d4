# Radius of curvature of a constant-curvature actuator, measured in a camera frame or predicted
# by a learned state model. A straight actuator has no finite radius and a failed fit has none at
# all: `status` says which, and radius_mm is then 0, never a made-up number.
# header.stamp: acquisition time of the frame or sensor sample it derives from.
std_msgs/Header header
uint8 STATUS_OK=0
uint8 STATUS_NO_FIT=1
uint8 STATUS_STRAIGHT=2
uint8 STATUS_DEGENERATE=3
string source               # "camera", "lstm", "ffnn", "sim"
uint8 status                # STATUS_OK: fitted; NO_FIT: fit failed; STRAIGHT: infinite radius; DEGENERATE: no arc
float64 radius_mm           # valid when status == STATUS_OK, else 0
float64 curvature_per_mm    # 1 / radius_mm when OK, 0 when STRAIGHT, else 0
float64 residual_mm         # RMS spread of the point distances around the fitted radius (camera), else 0
uint32 point_count          # skeleton points used by the fit (camera), else 0
float64[] centre_px         # fitted circle centre (u, v) in pixels for a camera fit, else empty
