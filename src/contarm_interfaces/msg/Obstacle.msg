# A spherical obstacle in the arm's workspace. A path is clear of it when every
# point is at least (diameter / 2 + safety_width) from `center`.

string id                         # unique name, used for RViz markers and messages
geometry_msgs/Point center        # [m] in contarm_base
float64 diameter                  # [m] > 0
float64 safety_width              # [m] >= 0, clearance kept beyond the surface
