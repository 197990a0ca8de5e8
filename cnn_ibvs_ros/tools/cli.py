"""The ``cnn_ibvs`` command line: one sub-command per core module.

Each sub-command lives in the module named in ``COMMANDS``; that module provides
``add_arguments(parser)`` and ``run(args) -> int``.  Modules are imported only when their
sub-command runs, so ``cnn_ibvs --help`` stays fast and torch is loaded only when needed.
"""
import argparse
import importlib
import sys

# name -> (module, one-line help)
COMMANDS = {
    'collect': ('cnn_ibvs_ros.learning.dataset_collect', 'render a labelled image dataset from the simulator'),
    'train': ('cnn_ibvs_ros.learning.training', 'train the pose CNN on a dataset'),
    'train-crop': ('cnn_ibvs_ros.learning.crop_training', 'train the crop stage (a second CNN on a full-resolution crop around the part)'),
    'evaluate': ('cnn_ibvs_ros.learning.evaluation', 'per-DOF error of a checkpoint on fresh or stored images'),
    'demo': ('cnn_ibvs_ros.tools.demo', 'closed-loop demo: simulator, estimator and controller over DDS'),
    'record': ('cnn_ibvs_ros.tools.bag_record', 'record topics to a rosbag2 (MCAP) bag without rosbag2'),
    'plot': ('cnn_ibvs_ros.tools.bag_plot', 'plot servo errors and commands from a bag to PNG'),
    'bench-sim': ('cnn_ibvs_ros.tools.bench_sim', 'simulator figures: physics real-time factor, frames/s'),
    'bench-net': ('cnn_ibvs_ros.tools.bench_net', 'network inference latency and training throughput'),
    'bench-align': ('cnn_ibvs_ros.tools.bench_align', 'the fine stage (cnn_aligned) against the CNN on rendered goal / current pairs'),
    'bench-loop': ('cnn_ibvs_ros.tools.bench_loop', 'image-to-estimate / image-to-command latency over DDS'),
    'scene-contrast': ('cnn_ibvs_ros.tools.scene_contrast', 'how much the part stood out in each trial of a demo run, against its outcome'),
    'faults': ('cnn_ibvs_ros.tools.faults', 'fault injection on the running loop (kills, garbage, clock stop) and a soak'),
    'stream-check': ('cnn_ibvs_ros.tools.stream_check', 'do camera frames of real sizes cross DDS between processes'),
}


def build_parser(argv):
    """Return the top-level parser; only the chosen sub-command's module is imported."""
    parser = argparse.ArgumentParser(
        prog='cnn_ibvs', description='CNN image-based visual servoing tools.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    chosen = next((a for a in argv if not a.startswith('-')), None)
    for name, (module_name, help_text) in COMMANDS.items():
        sub = subparsers.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(sub)
            sub.set_defaults(run=module.run)
    return parser


def main(argv=None):
    """Entry point of ``cnn_ibvs`` (also ``ros2 run cnn_ibvs_ros cnn_ibvs``)."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not hasattr(args, 'run'):
        parser.print_help()
        return 2
    return int(args.run(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
