"""The deployment files: compose.yaml (structure, and `docker-compose config` where a compose
client is installed), the Dockerfiles, the router configuration, and the Kubernetes manifests
against the Kubernetes API's JSON schemas (kubernetes-validate, strict: unknown fields fail)."""

from __future__ import annotations

import importlib.metadata
import re
import shutil
import subprocess
from pathlib import Path

import kubernetes_validate
import pytest
import yaml
import zenoh

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
K8S = DEPLOY / "k8s"
KUBERNETES_VERSION = "1.33.0"  # a schema set bundled by kubernetes-validate==1.37.0
SERVICES = ("perception", "pose_sampler", "sequencer")
SAMPLERS = ("pose_sampler", "pose_sampler_gpu")  # compose services: profiles cpu, gpu
ZENOH_VERSION = importlib.metadata.version("eclipse-zenoh")


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def k8s_documents() -> list[tuple[str, dict]]:
    """(file name, document) of every manifest the kustomization lists."""
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    return [
        (name, document)
        for name in kustomization["resources"]
        for document in yaml.safe_load_all((K8S / name).read_text())
        if document
    ]


# ----------------------------------------------------------------------------- compose


def test_compose_has_the_router_the_services_and_both_sampler_profiles(compose):
    services = compose["services"]
    assert set(services) == {"zenohd", "perception", *SAMPLERS, "sequencer"}
    assert services["pose_sampler"]["profiles"] == ["cpu"]
    assert services["pose_sampler_gpu"]["profiles"] == ["gpu"]
    devices = services["pose_sampler_gpu"]["deploy"]["resources"]["reservations"]["devices"]
    assert devices[0]["driver"] == "nvidia" and devices[0]["capabilities"] == ["gpu"]
    assert services["pose_sampler_gpu"]["environment"]["REBARTIE_DEVICE"] == "cuda"


def test_the_router_image_is_the_official_one_of_the_pinned_zenoh(compose):
    image = compose["services"]["zenohd"]["image"]
    assert image == f"${{ZENOHD_IMAGE:-eclipse/zenoh:{ZENOH_VERSION}}}"
    assert f"eclipse-zenoh=={ZENOH_VERSION}" in (ROOT / "constraints.txt").read_text()


def test_nothing_depends_on_a_profiled_service(compose):
    services = compose["services"]
    profiled = {name for name, service in services.items() if service.get("profiles")}
    for name, service in services.items():
        needs = service.get("depends_on", [])
        assert not profiled & set(needs), f"{name} depends on a profiled service"


def test_every_service_restarts_has_a_healthcheck_and_joins_the_router(compose):
    for name, service in compose["services"].items():
        assert service["restart"] == "unless-stopped", name
        assert service["healthcheck"]["test"], name
        if name == "zenohd":
            continue
        env = service["environment"]
        assert env["REBARTIE_BUS__MODE"] == "client", name
        assert env["REBARTIE_BUS__CONNECT"] == '["tcp/zenohd:7447"]', name
        assert env["REBARTIE_BUS__MULTICAST_SCOUTING"] == "false", name
        assert service["depends_on"] == ["zenohd"], name
        assert service["build"]["args"]["BASE_IMAGE"] == "${BASE_IMAGE:-python:3.11-slim}"


def test_the_sequencer_publishes_its_port_and_keeps_jobs_and_recordings_in_volumes(compose):
    sequencer = compose["services"]["sequencer"]
    assert sequencer["ports"] == ["${REBARTIE_HTTP_PORT:-8000}:8000"]
    volumes = [v.split(":") for v in sequencer["volumes"]]
    assert ["jobs", "/var/lib/rebartie"] in volumes
    assert ["recordings", "/var/lib/rebartie/recordings"] in volumes
    assert set(compose["volumes"]) == {"jobs", "recordings"}


COMPOSE_CLIENTS = [
    pytest.param(["docker-compose"], id="docker-compose"),
    pytest.param(["docker", "compose"], id="docker-compose-v2"),
]


@pytest.mark.parametrize("client", COMPOSE_CLIENTS)
@pytest.mark.parametrize("profile", ["cpu", "gpu"])
def test_compose_config_is_valid(client, profile):
    if shutil.which(client[0]) is None:
        pytest.skip(f"{client[0]} is not installed")
    if client == ["docker", "compose"]:
        probe = subprocess.run([*client, "version"], capture_output=True)
        if probe.returncode != 0:
            pytest.skip("the docker compose plugin is not installed")
    command = [*client, "-f", str(DEPLOY / "compose.yaml"), "--profile", profile, "config"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    resolved = yaml.safe_load(done.stdout)["services"]
    sampler = "pose_sampler" if profile == "cpu" else "pose_sampler_gpu"
    assert {"zenohd", "perception", "sequencer", sampler} <= set(resolved)  # 1.29 lists all


# ----------------------------------------------------------------------------- images


@pytest.mark.parametrize("service", SERVICES)
def test_each_dockerfile_is_multi_stage_pinned_and_runs_as_a_user(service):
    text = (DEPLOY / service / "Dockerfile").read_text()
    assert text.count("\nFROM ${BASE_IMAGE}") == 2  # a build stage and a runtime stage
    assert "ARG BASE_IMAGE=python:3.11-slim" in text
    assert "ARG WHEELHOUSE=deploy/no-wheelhouse" in text
    assert "COPY --from=build /opt/rebartie /opt/rebartie" in text
    assert "constraints.txt" in text  # pip installs under the repository's pins
    assert re.search(r"^USER rebartie$", text, re.M)
    assert re.search(r"^HEALTHCHECK ", text, re.M)
    for source in re.findall(r"^COPY (?!--from)(.+) \S+$", text, re.M):
        for path in source.split():
            if "$" not in path:
                assert (ROOT / path).exists(), f"{service}: COPY {path} does not exist"


def test_the_pose_sampler_image_has_a_cpu_and_a_cuda_variant(compose):
    builds = [compose["services"][name]["build"]["args"] for name in SAMPLERS]
    assert [args["DEVICE"] for args in builds] == ["cpu", "cuda"]
    assert builds[0]["TORCH_INDEX_URL"].endswith("/cpu")
    assert re.search(r"/cu\d+$", builds[1]["TORCH_INDEX_URL"])


def test_the_router_configuration_is_read_by_zenoh_itself():
    config = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "zenohd.json5"))
    assert config.get_json("mode") == '"router"'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert "tcp/0.0.0.0:7447" in config.get_json("listen/endpoints")


# ----------------------------------------------------------------------------- kubernetes


def test_the_kustomization_lists_every_manifest():
    listed = yaml.safe_load((K8S / "kustomization.yaml").read_text())["resources"]
    present = sorted(p.name for p in K8S.glob("*.yaml") if p.name != "kustomization.yaml")
    assert sorted(listed) == present


@pytest.mark.parametrize(
    ("name", "document"),
    k8s_documents(),
    ids=[f"{name}:{doc['kind']}/{doc['metadata']['name']}" for name, doc in k8s_documents()],
)
def test_each_manifest_is_valid_against_the_kubernetes_schema(name, document):
    kubernetes_validate.validate(document, KUBERNETES_VERSION, strict=True)


def _by_kind(kind: str) -> dict[str, dict]:
    return {d["metadata"]["name"]: d for _, d in k8s_documents() if d["kind"] == kind}


def test_deployments_select_their_pods_and_pin_their_images():
    for name, deployment in _by_kind("Deployment").items():
        spec = deployment["spec"]
        labels = spec["template"]["metadata"]["labels"]
        assert spec["selector"]["matchLabels"].items() <= labels.items(), name
        for container in spec["template"]["spec"]["containers"]:
            image = container["image"]
            assert re.fullmatch(r"[\w./-]+:\d[\w.-]*", image), f"{name}: unpinned {image}"
            assert container.get("livenessProbe"), name


def test_configmaps_and_claims_the_pods_use_exist():
    config_maps, claims = set(_by_kind("ConfigMap")), set(_by_kind("PersistentVolumeClaim"))
    for name, deployment in _by_kind("Deployment").items():
        pod = deployment["spec"]["template"]["spec"]
        for volume in pod.get("volumes", []):
            if "configMap" in volume:
                assert volume["configMap"]["name"] in config_maps, name
            if "persistentVolumeClaim" in volume:
                assert volume["persistentVolumeClaim"]["claimName"] in claims, name
        for container in pod["containers"]:
            for source in container.get("envFrom", []):
                assert source["configMapRef"]["name"] in config_maps, name


def test_the_gpu_sampler_lands_on_a_gpu_node_and_asks_for_one():
    pod = _by_kind("Deployment")["pose-sampler-gpu"]["spec"]["template"]["spec"]
    assert pod["nodeSelector"] == {"nvidia.com/gpu.present": "true"}
    container = pod["containers"][0]
    assert container["resources"]["limits"]["nvidia.com/gpu"] == 1
    assert {"name": "REBARTIE_DEVICE", "value": "cuda"} in container["env"]


def test_the_sequencer_keeps_recordings_on_a_volume_and_can_use_postgres():
    pod = _by_kind("Deployment")["sequencer"]["spec"]["template"]["spec"]
    mounts = {m["mountPath"]: m["name"] for m in pod["containers"][0]["volumeMounts"]}
    assert mounts["/var/lib/rebartie/recordings"] == "recordings"
    env = {e["name"]: e for e in pod["containers"][0]["env"]}
    assert env["REBARTIE_DATABASE_URL"]["valueFrom"]["secretKeyRef"]["optional"] is True


def test_the_router_config_map_is_the_router_configuration_file():
    data = _by_kind("ConfigMap")["zenohd-config"]["data"]["zenohd.json5"]
    assert data == (DEPLOY / "zenoh" / "zenohd.json5").read_text()
    bus = _by_kind("ConfigMap")["rebartie-bus"]["data"]
    assert bus["REBARTIE_BUS__CONNECT"] == '["tcp/zenohd:7447"]'
    router = _by_kind("Deployment")["zenohd"]["spec"]["template"]["spec"]["containers"][0]
    assert router["image"] == f"eclipse/zenoh:{ZENOH_VERSION}"
