"""Which DBSCAN clusters are rebar, and whether T-prev found the mesh."""

from __future__ import annotations

import numpy as np

from rebartie.perception.clustering import rebar_clusters, reference_cluster

NODE_CLUSTERS = np.array([0, 0, 2, 2, -1])  # verified nodes in clusters 0 and 2, one in none


def test_every_cluster_holding_a_verified_node_is_rebar():
    assert rebar_clusters(NODE_CLUSTERS).tolist() == [0, 2]
    assert rebar_clusters(np.zeros(0, int)).tolist() == []


def test_reference_on_a_node_cluster_is_that_cluster():
    assert reference_cluster(NODE_CLUSTERS, np.array([40, 3, 0])) == 0
    assert reference_cluster(NODE_CLUSTERS, np.array([0, 3, 40])) == 2


def test_reference_on_an_obstacle_cluster_means_t_prev_missed_the_mesh():
    assert reference_cluster(NODE_CLUSTERS, np.array([0, 50, 0])) is None  # no node in 1


def test_reference_near_no_cluster_means_t_prev_missed_the_mesh():
    assert reference_cluster(NODE_CLUSTERS, np.zeros(3, int)) is None
    assert reference_cluster(NODE_CLUSTERS, None) is None
