# A path for the end effector, in contarm_base [m]. Discretised by arc length
# into num_points points (0 means the default, 100).

# Path types
uint8 TYPE_LINE=0                 # start -> target
uint8 TYPE_POLYLINE=1             # start -> waypoints... -> target
uint8 TYPE_CIRCLE=2               # circle: center, radius, normal; starts at center + radius * in-plane x
uint8 TYPE_RECTANGLE=3            # 4 corners in waypoints, or center + width/height + normal + side_direction
uint8 TYPE_POINTS=4               # waypoints used as given (no resampling), e.g. a planned path

uint32 DEFAULT_NUM_POINTS=100

uint8 type                        # one of TYPE_*
geometry_msgs/Point start         # [m] line, polyline
geometry_msgs/Point target        # [m] line, polyline
geometry_msgs/Point[] waypoints   # [m] polyline midpoints; rectangle corners (in order); explicit points
geometry_msgs/Point center        # [m] circle and rectangle centre
geometry_msgs/Vector3 normal      # plane normal of circle/rectangle (need not be unit; zero = +z)
geometry_msgs/Vector3 side_direction  # rectangle: direction of the `width` side, in the plane (zero = in-plane x)
float64 radius                    # [m] circle, > 0
float64 width                     # [m] rectangle side along side_direction (square: width == height)
float64 height                    # [m] rectangle other side
uint32 num_points                 # points after discretisation; 0 = DEFAULT_NUM_POINTS
