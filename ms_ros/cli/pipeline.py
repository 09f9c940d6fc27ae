"""ms-pipeline: the tracker and segmentation nodes live on a camera topic, in one process.

    ms-pipeline [--ros-args -r /camera/image_raw:=/my/camera -p tracker_node:max_features:=500
                 --params-file config/pipeline.yaml ...]

Everything after --ros-args is ROS's: remappings and parameters apply to both
nodes (prefix a parameter with the node name to target one).
"""
import sys


def main(argv=None):
    argv = sys.argv if argv is None else [sys.argv[0], *argv]
    if any(a in ('-h', '--help') for a in argv[1:argv.index('--ros-args')
                                                if '--ros-args' in argv else None]):
        print(__doc__.strip())
        return 0
    extra = [a for a in argv[1:argv.index('--ros-args') if '--ros-args' in argv else None]]
    if extra:
        print(f'ms-pipeline: unexpected arguments {" ".join(extra)} (ROS arguments go after '
              '--ros-args)', file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from ms_ros.nodes.tracker_node import TrackerNode
    try:
        from ms_ros.nodes.segmentation_node import SegmentationNode
    except ImportError as err:
        print(f'ms-pipeline: segmentation node unavailable ({err})', file=sys.stderr)
        return 2

    rclpy.init(args=argv)
    nodes = []
    try:
        nodes.append(TrackerNode())
        nodes.append(SegmentationNode())
        # One executor thread is enough: the segmentation node segments in its own worker
        # thread, so a slow window never delays the tracker's next frame.
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as err:  # invalid parameters: one line, as for every tool
        print(f'ms-pipeline: {err}', file=sys.stderr)
        return 2
    finally:
        try:
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()
        except KeyboardInterrupt:  # a second Ctrl-C while shutting down: just go
            pass
    return 0


if __name__ == '__main__':
    sys.exit(main())
