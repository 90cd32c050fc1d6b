# rosdep keys contarm needs that rosdistro does not define (yet). Add this
# file to rosdep's sources once per machine (see README, "On a ROS 2 Jazzy install"):
#   echo "yaml file://$PWD/rosdep/contarm.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-contarm.list
#   rosdep update
# The pip versions match requirements.txt.
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags==0.11.9]
  ubuntu:
    pip:
      packages: [rosbags==0.11.9]
python3-mcap-ros2-support-pip:
  debian:
    pip:
      packages: [mcap==1.6.0, mcap-ros2-support==0.6.0]
  ubuntu:
    pip:
      packages: [mcap==1.6.0, mcap-ros2-support==0.6.0]
python3-torch-pip:
  debian:
    pip:
      packages: [torch==2.13.0]
  ubuntu:
    pip:
      packages: [torch==2.13.0]
python3-threadpoolctl-pip:
  debian:
    pip:
      packages: [threadpoolctl==3.8.0]
  ubuntu:
    pip:
      packages: [threadpoolctl==3.8.0]
python3-safetensors-pip:
  debian:
    pip:
      packages: [safetensors==0.8.0]
  ubuntu:
    pip:
      packages: [safetensors==0.8.0]
