"""The PhoXi render process serving scans itself over ROS (a real master, a real child process)."""

from __future__ import annotations

import numpy as np
import pytest

from tube_common.config import config_dir
from tube_common.errors import StateError
from yumi_sim.scene import load_scene
from yumi_sim.sensor_process import SensorProcess, take_snapshot
from yumi_sim.world import SimWorld

SERVICE = "/test_phoxi/get_point_cloud"


@pytest.fixture(scope="module")
def rendering(rospy_node):
    path = config_dir() / "scenes" / "small.yaml"
    world = SimWorld(load_scene(path))
    proc = SensorProcess(str(path))
    yield world, proc
    proc.close()
    world.close()


def test_the_served_cloud_is_the_render_of_the_simulators_snapshot_with_the_phantom_points(rendering, rospy_node):
    from tube_arrange.srv import GetPointCloud

    from tube_vision.conversions import msg_to_cloud

    world, proc = rendering
    extra_world = np.array([[0.40, 0.0, 0.10], [0.41, 0.01, 0.11], [0.42, -0.01, 0.12]], dtype=np.float32)
    answers = [(take_snapshot(world), 7, None), (take_snapshot(world), 7, extra_world)]

    def snapshots():
        if not answers:
            raise RuntimeError("no snapshot for you")
        return answers.pop(0)

    proc.serve_ros("test_phoxi", SERVICE, snapshots)
    rospy_node.wait_for_service(SERVICE, 10.0)
    scan = rospy_node.ServiceProxy(SERVICE, GetPointCloud)
    plain = msg_to_cloud(scan().cloud)
    with_phantom = msg_to_cloud(scan().cloud)
    assert proc.snapshots_served == 2

    # the same snapshot and seed rendered directly: the same cloud
    points, T_world_sensor, frame_id = proc.scan(take_snapshot(world), 7)
    assert frame_id and len(plain) > 10_000
    np.testing.assert_allclose(plain, points, atol=1e-6)
    # the phantom points come last, in the sensor frame
    assert len(with_phantom) == len(plain) + 3
    np.testing.assert_allclose(with_phantom[:-3], plain, atol=1e-6)
    R, t = T_world_sensor[:3, :3], T_world_sensor[:3, 3]
    np.testing.assert_allclose(with_phantom[-3:] @ R.T + t, extra_world, atol=1e-5)

    # a snapshot that fails: the caller gets the reason, and the next request still works
    with pytest.raises(rospy_node.ServiceException, match="could not take a snapshot: RuntimeError: no snapshot for you"):
        scan()
    answers.append((take_snapshot(world), 8, None))
    assert len(msg_to_cloud(scan().cloud)) > 10_000

    with pytest.raises(StateError, match="already serves scans"):
        proc.serve_ros("test_phoxi", SERVICE, snapshots)


def test_a_late_snapshot_fails_its_scan_and_is_never_used_for_the_next(rospy_node):
    """The simulator answers the first request after the child gave up on it: that scan fails
    with the reason, and the next scan renders the next snapshot, not the late one."""
    import time

    from tube_arrange.srv import GetPointCloud

    from tube_vision.conversions import msg_to_cloud

    path = config_dir() / "scenes" / "small.yaml"
    world = SimWorld(load_scene(path))
    proc = SensorProcess(str(path))
    try:
        seeds = iter([1, 2])

        def snapshots():
            seed = next(seeds)
            if seed == 1:
                time.sleep(1.0)
            return take_snapshot(world), seed, None

        service = "/test_phoxi_late/get_point_cloud"
        proc.serve_ros("test_phoxi_late", service, snapshots, snapshot_timeout_s=0.3)
        rospy_node.wait_for_service(service, 10.0)
        scan = rospy_node.ServiceProxy(service, GetPointCloud)
        with pytest.raises(rospy_node.ServiceException, match="gave no snapshot within 0.3 s"):
            scan()
        time.sleep(1.0)  # the late answer arrives in the meantime
        second = msg_to_cloud(scan().cloud)
        by_seed = {seed: proc.scan(take_snapshot(world), seed)[0] for seed in (1, 2)}
        assert len(by_seed[1]) != len(by_seed[2]) or not np.allclose(by_seed[1], by_seed[2])
        np.testing.assert_allclose(second, by_seed[2], atol=1e-6)
    finally:
        proc.close()
        world.close()
