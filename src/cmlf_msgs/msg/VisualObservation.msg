# One visual observation of the filter's step grid (DESIGN.md section 6).
# header.stamp is the step time t_k; header.frame_id the camera optical frame.

std_msgs/Header header
sensor_msgs/Image gray               # 32FC1 128x128, masked grayscale in [0, 1]
sensor_msgs/Image depth              # 32FC1 128x128, masked depth (m), NaN -> 0, clipped to [0, 1]
sensor_msgs/RegionOfInterest roi     # the square crop in the full-resolution image (pixels)
float32 mask_coverage                # fraction of the crop covered by the object mask, [0, 1]
float32 reference_low_gray           # median gray of the table reference region outside the mask, [0, 1]; NaN: none
float32 reference_high_gray          # median gray of the background reference region, [0, 1]; NaN: none
bool valid                           # false when no usable frame or mask existed for t_k
