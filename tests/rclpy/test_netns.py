"""The node over real, non-loopback interfaces on hosts with several of them (network namespaces
and veth pairs, `netns.py`): 640x480 rgb8 + 32FC1 + camera_info at 30 Hz from a Fast DDS camera
on another host. With the default `dds_interfaces: [auto]` no pair is lost in a run where the
kernel drops no packet; with `[all]` the camera's writers send every image to each of the node's
addresses and the gigabit link cannot carry the copies. Skipped where namespaces cannot be made
(not root, no `ip netns`, no `tc`)."""

import pytest

from netns import TwoHosts, unavailable

WHY = unavailable()
pytestmark = pytest.mark.skipif(WHY is not None, reason=f"network namespaces: {WHY}")


def describe(result, report):
    return f"{result}\n{report}"


def clean_run(pairs, tries=3):
    """One 30 Hz run of `pairs` in which the kernel dropped nothing on the way, and the runs before
    it. A packet the kernel drops (seen: one IP reassembly failure in 444,300 fragments, on a
    loaded 2-core VM) loses its sample whatever the node does, so such a run is made again; a loss
    the kernel did not count is the node's and fails at once."""
    dropped = []
    for _ in range(tries):
        with TwoHosts() as hosts:
            result, report = hosts.bench(pairs / 30.0)
        if all(n == 0 for n in result["kernel_drops"].values()):
            return result, report, dropped
        lost = result["lost_rgb"] + result["lost_depth"]
        assert lost <= sum(result["kernel_drops"].values()), describe(result, report)
        dropped.append(result["kernel_drops"])
    raise AssertionError(f"the kernel dropped packets in each of {tries} runs: {dropped}")


def test_default_interfaces_lose_no_pair_over_a_lan():
    pairs = 300
    result, report, dropped = clean_run(pairs)
    info = f"{describe(result, report)}\nruns before it with kernel drops: {dropped}"
    assert result["published"] == pairs, info
    # The camera's writers may match the node's readers a moment before the node's readers know
    # the writers: the first frame or two then go unread (discovery, not the link). Past them
    # every pair reached the node, and every pair it served came back to the camera host.
    unread = pairs - result["rgb"]
    unanswered = result["unanswered"]
    assert 0 <= unread <= 3 and unanswered[:unread] == list(range(unread)), info
    streamed = pairs - unread
    # Past them nothing was lost: no gap in either publisher's sequence numbers (the node counts
    # them), in a run where the kernel dropped no packet on the way (`TwoHosts.drops`).
    assert result["lost_rgb"] == 0 and result["lost_depth"] == 0, info
    assert result["depth"] >= streamed, info
    assert result["unpaired"] == 0 and result["colour_only"] == 0, info
    # A pair that arrives while the node is busy with the one before is dropped and counted (its
    # one-frame slot, as on any host whose cores are taken): not a loss on the link.
    assert result["processed"] + result["dropped"] == streamed, info
    assert len(unanswered) == unread + result["dropped"], info
    assert result["answered"] == result["processed"] >= streamed // 2, info


def test_all_interfaces_lose_pairs_on_such_a_host():
    pairs = 300
    with TwoHosts() as hosts:
        result, report = hosts.bench(pairs / 30.0, node_args=["-p", "dds_interfaces:=[all]"])
    # The camera could not even publish at 30 Hz, or frames were lost on the way.
    assert result["answered"] < pairs, describe(result, report)

