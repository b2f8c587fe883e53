"""Which DBSCAN clusters are rebar: the paper's reference comparison and its fallbacks."""

from __future__ import annotations

import numpy as np

from rebartie.perception.clustering import reference_cluster, select_rebar_clusters

NODE_CLUSTERS = np.array([0, 0, 2, 2])  # four verified nodes in clusters 0 and 2
RADII = np.array([0.006, 0.006, 0.006, 0.006])


def test_without_reference_every_node_cluster_is_rebar():
    assert select_rebar_clusters(NODE_CLUSTERS, RADII, None).tolist() == [0, 2]


def test_reference_on_a_node_cluster_keeps_layers_of_the_same_bar_size():
    reference = np.array([40, 3, 0])
    assert reference_cluster(NODE_CLUSTERS, reference) == 0
    assert select_rebar_clusters(NODE_CLUSTERS, RADII, reference).tolist() == [0, 2]


def test_reference_drops_node_clusters_of_another_bar_size():
    radii = np.array([0.006, 0.006, 0.016, 0.016])
    assert select_rebar_clusters(NODE_CLUSTERS, radii, np.array([40, 0, 0])).tolist() == [0]


def test_reference_on_an_obstacle_cluster_falls_back_to_the_node_clusters():
    reference = np.array([0, 50, 0])  # cluster 1 holds no verified node
    assert reference_cluster(NODE_CLUSTERS, reference) is None
    assert select_rebar_clusters(NODE_CLUSTERS, RADII, reference).tolist() == [0, 2]


def test_reference_near_no_cluster_falls_back():
    assert reference_cluster(NODE_CLUSTERS, np.zeros(3, int)) is None
    assert select_rebar_clusters(NODE_CLUSTERS, RADII, np.zeros(3, int)).tolist() == [0, 2]
