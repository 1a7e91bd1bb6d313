"""Morphology graphs: Centipede-4/6/8 (NerveNet's graph) and Gymnasium's robots."""

import gymnasium as gym
import mujoco
import pytest
import torch

import gnnpolicy
from gnnpolicy.envs import CentipedeEnv
from gnnpolicy.robots import robot_facts
from gnnpolicy.graph import EDGE_TYPES, ObservationMap, RobotGraph

CENTIPEDE_LAYOUT = CentipedeEnv.OBSERVATION_LAYOUT


def centipede_graph(n, **kwargs):
    return gnnpolicy.make_graph(f"gnnpolicy/Centipede-{n}-v0", **kwargs)


def undirected(graph):
    src, dst = graph.edge_index
    names = graph.node_names
    return {frozenset((names[s], names[d])) for s, d in zip(src.tolist(), dst.tolist())}


def test_centipede6_is_nervenets_graph():
    g = centipede_graph(6)
    assert g.num_nodes == 17 and g.num_tree_edges == 16 and g.num_edges == 32
    expected = {
        ("root", "lefthip_0"), ("root", "righthip_1"), ("root", "body_1"),
        ("body_1", "bodyupdown_1"), ("body_2", "bodyupdown_2"), ("body_1", "body_2"),
        ("body_1", "lefthip_2"), ("body_1", "righthip_3"),
        ("body_2", "lefthip_4"), ("body_2", "righthip_5"),
    } | {(f"{'left' if i % 2 == 0 else 'right'}hip_{i}", f"ankle_{i}") for i in range(6)}
    assert undirected(g) == {frozenset(e) for e in expected}
    assert set(g.node_type_names) == {"root", "lefthip", "righthip", "ankle", "body", "bodyupdown"}
    assert g.node_type_names[g.node_names.index("righthip_3")] == "righthip"


@pytest.mark.parametrize("n,nodes", [(4, 11), (6, 17), (8, 23)])
def test_centipede_sizes_and_shared_vocabulary(n, nodes):
    g = centipede_graph(n)
    assert g.num_nodes == nodes and g.num_tree_edges == nodes - 1  # a tree
    assert g.type_vocabulary == gnnpolicy.CentipedeEnv.NODE_TYPE_VOCABULARY
    assert g.num_actions == 2 * n + 2 * (n // 2 - 1)


def test_actuator_nodes_follow_actuator_order():
    g = centipede_graph(6)
    model = gym.make("gnnpolicy/Centipede-6-v0").unwrapped.model
    names = [model.actuator(a).name for a in range(model.nu)]
    assert [g.node_names[i] for i in g.actuator_nodes.tolist()] == names
    assert not g.actuated_mask[0]  # the root has no motor
    values = torch.arange(17.0).expand(3, -1)
    action = g.node_values_to_action(values)
    assert action.shape == (3, 16)
    assert action[0, 8].item() == g.node_names.index("body_1")


def test_disabled_legs_stay_as_unactuated_nodes():
    g = gnnpolicy.make_graph("gnnpolicy/CpCentipede-6-v0")
    assert g.num_nodes == 17 and g.num_actions == 12
    unactuated = [n for n, a in zip(g.node_names, g.actuated_mask.tolist()) if not a]
    assert unactuated == ["root", "lefthip_0", "ankle_0", "righthip_1", "ankle_1"]


def test_adjacency_matrices():
    g = centipede_graph(6)
    a = g.adjacency()
    assert torch.allclose(a, a.T)
    deg = torch.tensor([3.0, 2.0])  # root: 3 neighbours; lefthip_0: 2 (+1 self loop each)
    assert a[0, 0] == pytest.approx(1 / (deg[0] + 1))
    assert a[0, 1] == pytest.approx(1 / ((deg[0] + 1) * (deg[1] + 1)) ** 0.5)
    m = g.message_adjacency()
    assert m.shape == (len(EDGE_TYPES), 17, 17)
    assert torch.allclose(m.sum(dim=(0, 2)), torch.ones(17))  # mean over incoming edges
    assert m[EDGE_TYPES.index("to_child"), 2, 1] == 1.0  # ankle_0's only message: from lefthip_0


def test_seed2_options():
    g = centipede_graph(4, self_loops=True, broadcast_from="last")
    last = g.num_nodes - 1
    types = g.edge_type.tolist()
    assert types.count(EDGE_TYPES.index("self")) == g.num_nodes
    broadcast = g.edge_index[:, g.edge_type == EDGE_TYPES.index("broadcast")]
    assert (broadcast[0] == last).all() and broadcast.shape[1] == g.num_nodes - 1


GYM_ROBOTS = {
    # env id: (nodes, actions, root joint names)
    "Ant-v5": (9, 8, ["root"]),
    "HalfCheetah-v5": (7, 6, ["rootx", "rootz", "rooty"]),
    "Hopper-v5": (4, 3, ["rootx", "rootz", "rooty"]),
    "Walker2d-v5": (7, 6, ["rootx", "rootz", "rooty"]),
    "Swimmer-v5": (3, 2, ["slider1", "slider2", "free_body_rot"]),
    "Humanoid-v5": (18, 17, ["root"]),
    "Reacher-v5": (3, 2, ["target_x", "target_y"]),
    "InvertedPendulum-v5": (3, 1, []),
    "InvertedDoublePendulum-v5": (4, 1, []),
    "Pusher-v5": (8, 7, ["obj_slidey", "obj_slidex", "goal_slidey", "goal_slidex"]),
    "HumanoidStandup-v5": (18, 17, ["root"]),
}


@pytest.mark.parametrize("env_id", sorted(GYM_ROBOTS))
def test_gymnasium_robot_graphs_and_maps(env_id):
    nodes, actions, root_joints = GYM_ROBOTS[env_id]
    env = gym.make(env_id)
    model = env.unwrapped.model
    g = RobotGraph.from_mujoco(model)
    assert (g.num_nodes, g.num_actions) == (nodes, actions)
    assert [model.joint(j).name for j in g.node_joints[0]] == root_joints
    assert g.num_tree_edges == nodes - 1
    obs_map = ObservationMap.from_layout(model, g, robot_facts(env_id).layout)
    assert obs_map.obs_size == env.observation_space.shape[0]
    # every observation entry lands on at least one node
    assert set(obs_map.index[obs_map.mask].tolist()) == set(range(obs_map.obs_size))


def test_halfcheetah_chain():
    g = RobotGraph.from_mujoco(gym.make("HalfCheetah-v5").unwrapped.model)
    parent = {g.node_names[i]: g.node_names[p] for i, p in enumerate(g.parent.tolist()) if p >= 0}
    assert parent == {
        "bthigh": "root", "bshin": "bthigh", "bfoot": "bshin",
        "fthigh": "root", "fshin": "fthigh", "ffoot": "fshin",
    }


def test_humanoid_multi_joint_bodies():
    g = RobotGraph.from_mujoco(gym.make("Humanoid-v5").unwrapped.model)
    parent = {g.node_names[i]: g.node_names[p] for i, p in enumerate(g.parent.tolist()) if p >= 0}
    assert parent["abdomen_y"] == "abdomen_z"  # same body: star around the body's first joint
    assert parent["abdomen_x"] == "abdomen_z"  # pelvis' joint hangs on lwaist's first joint
    assert parent["right_hip_z"] == "right_hip_x"
    assert parent["right_knee"] == "right_hip_x"


def test_centipede_observation_map_entries():
    model = mujoco.MjModel.from_xml_string(gnnpolicy.centipede_xml(6))
    g = RobotGraph.from_mujoco(model)
    m = ObservationMap.from_layout(model, g, CENTIPEDE_LAYOUT)
    assert m.obs_size == 139 and m.num_features == 17
    assert m.mask.sum(1).tolist() == [17] + [8] * 16
    nq2, nv = model.nq - 2, model.nv
    cfrc = lambda body: list(range(nq2 + nv + 6 * body, nq2 + nv + 6 * body + 6))  # noqa: E731
    # root: qpos z + quaternion, root qvel, torso_0's contact force
    assert m.index[0].tolist() == [0, 1, 2, 3, 4] + list(range(21, 27)) + cfrc(1)
    ankle = g.node_names.index("ankle_2")
    jnt = model.joint("ankle_2")
    expected = [jnt.qposadr[0] - 2, nq2 + jnt.dofadr[0]] + cfrc(model.body("frontFoot_2").id)
    assert m.index[ankle, :8].tolist() == expected
    assert (m.index[ankle, 8:] == 139).all()  # padding
    # both body joints read their torso's force
    for name in ("body_2", "bodyupdown_2"):
        assert m.index[g.node_names.index(name), 2:8].tolist() == cfrc(model.body("torso_2").id)
    obs = torch.arange(139.0)
    feats = m(obs)
    assert feats[ankle, :8].tolist() == [float(i) for i in expected]
    assert (feats[ankle, 8:] == 0).all()


def test_errors():
    with pytest.raises(ValueError, match="no joints"):
        RobotGraph.from_mujoco(mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>"))
    model = mujoco.MjModel.from_xml_string(gnnpolicy.centipede_xml(6))
    g = RobotGraph.from_mujoco(model)
    m = ObservationMap.from_layout(model, g, CENTIPEDE_LAYOUT)
    with pytest.raises(ValueError, match="has 140 values but the graph's map expects 139"):
        m(torch.zeros(140))
    with pytest.raises(ValueError, match="not in type_vocabulary"):
        RobotGraph.from_mujoco(model, type_vocabulary=("root", "ankle"))
    with pytest.raises(ValueError, match="broadcast_from='nope' is not a node"):
        RobotGraph.from_mujoco(model, broadcast_from="nope")
    with pytest.raises(ValueError, match="no observation layout is known for 'Foo-v5'"):
        robot_facts("Foo-v5")
    with pytest.raises(ValueError, match="expected per-node values with last dimension 17"):
        g.node_values_to_action(torch.zeros(3, 16))
