"""The KubeRay manifest (deploy/manifest.py), rendered from a profile's [cluster] and validated
offline: the RayCluster against KubeRay v1.5.0's published schema, the Secret and the volume
claim with kubernetes-validate. The validation is shown to catch a broken object."""

import base64
import copy
import subprocess
import sys

import pytest
import yaml

from deploy import cluster, manifest
from services.common.config import ConfigError
from tests.league_db.conftest import ROOT

PROFILE = """
[cluster]
name = "league-a"
namespace = "rl"
image = "registry.example/pounce:cuda"
gpu_workers = 2
max_gpu_workers = 8
gpus_per_worker = 1
runs_storage_class = "nfs"
"""


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("manifest")
    cluster.make_credentials(tmp / "creds", ips=["10.0.0.1"])
    (tmp / "p.toml").write_text(PROFILE)
    done = subprocess.run([sys.executable, "-m", "deploy.manifest", "--profile", str(tmp / "p.toml"),
                           "--credentials", str(tmp / "creds")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (tmp / "out.yaml").write_text(done.stdout)
    return tmp, [o for o in yaml.safe_load_all(done.stdout) if o]


def test_the_rendered_manifest_validates_offline_and_carries_the_door(rendered):
    tmp, objects = rendered
    assert [o["kind"] for o in objects] == ["Secret", "PersistentVolumeClaim", "PersistentVolumeClaim", "RayCluster"]
    assert manifest.check(objects) == []
    again = subprocess.run([sys.executable, "-m", "deploy.manifest", "--check", str(tmp / "out.yaml")], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "4 objects ok" in again.stdout, again.stderr
    secret, claim, runs, ray = objects
    # Every node's credentials, the Zenoh member pair included, and never the CA's key.
    assert set(secret["data"]) == set(cluster.credential_files()) and "ca.key" not in secret["data"]
    assert base64.b64decode(secret["data"][cluster.TOKEN_FILE]).decode() == (tmp / "creds" / cluster.TOKEN_FILE).read_text()
    head = ray["spec"]["headGroupSpec"]
    assert head["rayStartParams"]["dashboard-host"] == "127.0.0.1"
    assert "pounce_league_db" in head["rayStartParams"]["resources"]
    (head_container,) = head["template"]["spec"]["containers"]
    assert {m["mountPath"] for m in head_container["volumeMounts"]} == {manifest.CREDENTIALS_MOUNT, manifest.DB_MOUNT,
                                                                         manifest.RUNS_MOUNT}
    (group,) = ray["spec"]["workerGroupSpecs"]
    assert (group["replicas"], group["maxReplicas"]) == (2, 8)
    (worker,) = group["template"]["spec"]["containers"]
    assert worker["resources"]["limits"]["nvidia.com/gpu"] == "1" and worker["image"] == "registry.example/pounce:cuda"
    # The run folder (the learners' checkpoints) is one volume every pod mounts.
    assert {m["mountPath"] for m in worker["volumeMounts"]} == {manifest.CREDENTIALS_MOUNT, manifest.RUNS_MOUNT}
    assert runs["spec"]["accessModes"] == ["ReadWriteMany"] and runs["spec"]["storageClassName"] == "nfs"
    for container in (head_container, worker):
        env = {e["name"]: e["value"] for e in container["env"]}
        assert env["RAY_AUTH_MODE"] == "token" and env["RAY_USE_TLS"] == "1"
        assert env["RAY_AUTH_TOKEN_PATH"].startswith(manifest.CREDENTIALS_MOUNT)
    assert claim["spec"]["resources"]["requests"]["storage"] == "20Gi"


def test_the_check_catches_broken_objects(rendered):
    _, objects = rendered
    ray = copy.deepcopy(objects[3])
    ray["spec"]["workerGroupSpecs"][0]["replicas"] = "two"  # an integer field
    del ray["spec"]["headGroupSpec"]["template"]
    claim = copy.deepcopy(objects[1])
    claim["spec"]["accessModes"] = "ReadWriteOnce"  # a list field
    problems = manifest.check([objects[0], claim, objects[2], ray])
    assert any("RayCluster/league-a" in p and "replicas" in p for p in problems), problems
    assert any("RayCluster/league-a" in p and "template" in p for p in problems), problems
    assert any("PersistentVolumeClaim" in p for p in problems), problems


def test_a_bad_cluster_section_and_missing_credentials_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="gpu_workers"):
        (tmp_path / "p.toml").write_text("[cluster]\ngpu_workers = 5\nmax_gpu_workers = 2\n")
        manifest.load_cluster(tmp_path / "p.toml")
    with pytest.raises(FileNotFoundError, match="Ray credentials missing"):
        manifest.render(manifest.ClusterSection(), tmp_path / "nothing")
