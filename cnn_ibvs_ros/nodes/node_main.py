"""The one ``main()`` body shared by the package's nodes (ros2/demos conventions)."""
import rclpy
from rclpy.executors import ExternalShutdownException


def run_node(node_class, args=None, fatal=(ValueError,)):
    """Init rclpy, build ``node_class()``, spin until Ctrl-C or shutdown, clean up.

    An exception of a ``fatal`` type while building the node (a bad parameter, a missing
    model) is logged as one FATAL line naming the problem instead of a traceback; the
    return value is then 1 (the process exit status), else 0.
    """
    rclpy.init(args=args)
    try:
        node = node_class()
    except fatal as exc:
        name = getattr(node_class, 'NODE_NAME', node_class.__name__)
        rclpy.logging.get_logger(name).fatal(str(exc))
        rclpy.try_shutdown()
        return 1
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
