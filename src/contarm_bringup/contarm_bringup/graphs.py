"""The graphs contarm runs, described once as data (no ROS, no launch): which nodes, their names,
the launch arguments a user sets, and how each argument reaches the nodes' parameters.

The launch files (`ros2 launch contarm_bringup sim.launch.py ...`) are generated from this
description by `launch_description(graph)`; `ros2 launch ... --show-args` lists the arguments.
Every graph takes a `namespace` (two arms, or a simulated and a real one, side by side on one
domain) and a `params_file` keyed by node name (`/**/cosserat: ros__parameters: ...`, so that it
applies in any namespace), shipped in `config/<graph>.yaml`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

REQUIRED = None   # an argument without a default: `ros2 launch` refuses to start without it


@dataclass(frozen=True)
class Argument:
    name: str
    default: str | None
    description: str
    typed: bool = False   # the value is YAML (a bool, a number) for the node, not text ('' stays '')


@dataclass(frozen=True)
class NodeSpec:
    package: str
    executable: str
    name: str                                   # the node's name, as the executable names itself
    arguments: dict[str, str] = field(default_factory=dict)   # parameter -> launch argument
    remappings: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Graph:
    name: str
    description: str
    arguments: tuple[Argument, ...]
    nodes: tuple[NodeSpec, ...]


COMMON = (Argument("namespace", "", "namespace of every node and topic of the graph ('' = none)"),
          Argument("config", "roboarm", "arm configuration: a YAML path or a shipped name"))
MODELS = (Argument("forward_model", REQUIRED, "forward NARX model directory (train --direction forward)"),
          Argument("inverse_model", "", "inverse NARX model directory ('' = refine with the forward model)"))
NARX = NodeSpec("contarm_model", "narx_node", "narx", {"config": "config", "forward_model": "forward_model",
                                                        "inverse_model": "inverse_model"})
PLANNER = NodeSpec("contarm_planner", "planner_node", "planner", {"config": "config", "pace": "pace"})
PACE = Argument("pace", "clock", "planner: clock (one point per sample: the real arm) or measurement (with lockstep)")
STEREO = NodeSpec("contarm_vision", "stereo_node", "stereo", {"calibration": "calibration", "qos": "image_qos",
                                                              "transport": "image_transport"})
VISION_ARGS = (Argument("calibration", REQUIRED, "stereo calibration YAML (calibrate stereo, then base)"),
               Argument("image_qos", "sensor_data", "image subscriptions: sensor_data or reliable"),
               Argument("image_transport", "raw", "raw (sensor_msgs/Image) or compressed (jpeg/png)"))

GRAPHS = {
    "sim": Graph("sim", "the simulated arm with the model and the planner",
                 COMMON + MODELS + (PACE, Argument("lockstep", "false", "cosserat_node advances one sample per command "
                                                         "(then pace:=measurement)", typed=True),
                                    Argument("cameras", "none", "cosserat_node renders camera images: 'none', "
                                             "'default' the simulated rig, or a calibration YAML"),
                                    Argument("dynamics", "true", "cosserat_node's rod: true the dynamic twin "
                                             "(inertia, damping, friction), false quasi-static", typed=True)),
                 (NodeSpec("contarm_sim", "cosserat_node", "cosserat",
                           {"config": "config", "lockstep": "lockstep", "cameras": "cameras", "dynamics": "dynamics"}),
                  NARX, PLANNER)),
    "hardware": Graph("hardware", "RoboArm: the driver, stereo LED tracking, the model and the planner",
                      COMMON + MODELS + (PACE, Argument("port", REQUIRED, "serial port of the PIC32 bridge"),
                                         Argument("baud", "1000000", "baud rate of the bridge", typed=True))
                      + VISION_ARGS,
                      (NodeSpec("contarm_hw", "roboarm_node", "roboarm", {"config": "config", "port": "port",
                                                                          "baud": "baud"}),
                       STEREO, NARX, PLANNER)),
    "vision": Graph("vision", "stereo LED tracking: camera images in, ee_position out",
                    (COMMON[0],) + VISION_ARGS, (STEREO,)),
    "record": Graph("record", "a rosbag2 (MCAP) recording of the graph's topics",
                    (COMMON[0], Argument("output", "", "bag directory to create ('' = ./rosbag2_<date>-<time>)")),
                    (NodeSpec("contarm_bringup", "recorder_node", "recorder", {"output": "output"}),)),
}

def node_commands(graph_name: str, values: dict[str, str], parameters: dict[str, dict] | None = None,
                  remappings: dict[str, dict] | None = None) -> list[tuple[str, list[str]]]:
    """The graph's nodes as processes of their own, without `ros2 launch` (demo, report, tests):
    (node name, argv) per node, with what the launch file gives it: the graph's parameter file,
    then the parameters its launch arguments set from `values` (argument -> text, defaults
    for the rest), then `parameters[node name]` and `remappings[node name]` on top."""
    import yaml
    from ament_index_python.packages import get_package_share_directory
    from contarm_common.executables import find_executable

    from contarm_bringup.graph import ros_args

    graph = GRAPHS[graph_name]
    known = {a.name: a for a in graph.arguments}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ValueError(f"graph {graph_name!r} has no argument {unknown[0]!r} (it has {sorted(known)})")
    missing = [a.name for a in graph.arguments if a.default is REQUIRED and a.name not in values]
    if missing:
        raise ValueError(f"graph {graph_name!r} needs the argument {missing[0]!r}")
    params_file = f"{get_package_share_directory('contarm_bringup')}/config/{graph.name}.yaml"
    commands = []
    for spec in graph.nodes:
        params = {}
        for parameter, argument in spec.arguments.items():
            text = values.get(argument, known[argument].default)
            if known[argument].typed:
                params[parameter] = yaml.safe_load(text)
            elif isinstance(yaml.safe_load(text or "''"), str):
                params[parameter] = text
            else:   # text YAML would read as a number or a bool ('1', 'off'): quoted, as the launch file passes it
                params[parameter] = "'" + text.replace("'", "''") + "'"
        params.update((parameters or {}).get(spec.name, {}))
        remaps = {**dict(spec.remappings), **(remappings or {}).get(spec.name, {})}
        argv = [str(find_executable(spec.package, spec.executable)), *ros_args(params, remaps or None)]
        argv[2:2] = ["--params-file", params_file]
        if values.get("namespace"):
            argv += ["-r", f"__ns:=/{values['namespace'].strip('/')}"]
        commands.append((spec.name, argv))
    return commands


def launch_description(graph_name: str):
    """The launch.LaunchDescription of a graph (imports launch and launch_ros only here)."""
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node
    from launch_ros.parameter_descriptions import ParameterValue

    graph = GRAPHS[graph_name]
    typed = {a.name for a in graph.arguments if a.typed}
    share = get_package_share_directory("contarm_bringup")
    actions = [DeclareLaunchArgument(a.name, description=a.description,
                                     **({} if a.default is REQUIRED else {"default_value": a.default}))
               for a in graph.arguments]
    actions.append(DeclareLaunchArgument("params_file", default_value=f"{share}/config/{graph.name}.yaml",
                                         description="parameter YAML keyed by node name (/**/<node>)"))
    for spec in graph.nodes:
        overrides = {parameter: ParameterValue(LaunchConfiguration(argument),
                                               value_type=None if argument in typed else str)
                     for parameter, argument in spec.arguments.items()}
        actions.append(Node(package=spec.package, executable=spec.executable, name=spec.name,
                            namespace=LaunchConfiguration("namespace"), output="screen",
                            parameters=[LaunchConfiguration("params_file"), overrides],
                            remappings=list(spec.remappings)))
    return LaunchDescription(actions)
