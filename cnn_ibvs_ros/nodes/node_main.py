"""The one ``main()`` body shared by the package's nodes (ros2/demos conventions)."""
import rclpy
from rclpy.executors import ExternalShutdownException

from cnn_ibvs_ros.core.realtime import set_process_priority


def run_node(node_class, args=None, fatal=(ValueError,)):
    """Init rclpy, build ``node_class()``, spin until Ctrl-C or shutdown, clean up.

    An exception of a ``fatal`` type while building the node (a bad parameter, a missing
    model) is logged as one FATAL line naming the problem instead of a traceback; the
    return value is then 1 (the process exit status), else 0.  A node with a
    ``thread_priority`` parameter gets it for every thread of the process (as ``chrt -f``).
    """
    rclpy.init(args=args)
    try:
        node = node_class()
    except fatal as exc:
        name = getattr(node_class, 'NODE_NAME', node_class.__name__)
        rclpy.logging.get_logger(name).fatal(str(exc))
        rclpy.try_shutdown()
        return 1
    if node.has_parameter('thread_priority'):
        apply_thread_priority(node, node.get_parameter('thread_priority').value)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def apply_thread_priority(node, priority):
    """Give the process's threads ``priority`` (see core.realtime); log what they got."""
    problem = set_process_priority(priority)
    if problem:
        node.get_logger().warn(f'thread_priority {priority}: {problem}; running with normal '
                               'scheduling')
    elif priority:
        node.get_logger().info(f'threads scheduled SCHED_FIFO, priority {priority}')
