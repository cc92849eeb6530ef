//! Which network interface `dds_interfaces: [auto]` means: the one the host routes DDS
//! discovery multicast out of, or loopback when the host has no such route or asks for
//! localhost-only discovery (`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, `ROS_LOCALHOST_ONLY=1`).

use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};

/// The SPDP multicast group and domain-0 port: the route to it is the route discovery takes.
const DISCOVERY_GROUP: SocketAddr =
    SocketAddr::new(IpAddr::V4(Ipv4Addr::new(239, 255, 0, 1)), 7400);

/// What `auto` resolved to, and why (for the start-up log).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AutoInterface {
    pub address: IpAddr,
    pub reason: &'static str,
}

/// `auto` from the environment and the routing table. A UDP `connect` only looks the route up;
/// nothing is sent.
pub fn auto_interface() -> AutoInterface {
    let range = std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE").unwrap_or_default();
    let localhost_only = std::env::var("ROS_LOCALHOST_ONLY").unwrap_or_default();
    choose(&range, &localhost_only, route_source(DISCOVERY_GROUP))
}

/// The local address the kernel would send from towards `to`, if it has a route there.
fn route_source(to: SocketAddr) -> Option<IpAddr> {
    let socket = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).ok()?;
    socket.connect(to).ok()?;
    Some(socket.local_addr().ok()?.ip())
}

fn choose(range: &str, localhost_only: &str, routed: Option<IpAddr>) -> AutoInterface {
    let loopback = |reason| AutoInterface {
        address: Ipv4Addr::LOCALHOST.into(),
        reason,
    };
    if range.trim().eq_ignore_ascii_case("localhost") {
        return loopback("ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST");
    }
    if localhost_only.trim() == "1" {
        return loopback("ROS_LOCALHOST_ONLY=1");
    }
    match routed {
        Some(ip) if !ip.is_loopback() && !ip.is_unspecified() => AutoInterface {
            address: ip,
            reason: "the interface of the route to the discovery multicast group",
        },
        _ => loopback("no route to the discovery multicast group"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routed_interface_unless_localhost_is_asked_for() {
        let lan: IpAddr = "192.168.1.20".parse().unwrap();
        assert_eq!(choose("", "", Some(lan)).address, lan);
        assert_eq!(choose("SUBNET", "0", Some(lan)).address, lan);
        for (range, only) in [("LOCALHOST", ""), ("localhost", ""), ("", "1")] {
            assert!(choose(range, only, Some(lan)).address.is_loopback());
        }
        assert!(choose("", "", None).address.is_loopback());
        assert!(choose("", "", Some(Ipv4Addr::UNSPECIFIED.into()))
            .address
            .is_loopback());
    }

    #[test]
    fn the_route_lookup_answers_on_this_host() {
        // Whatever the host's interfaces, a route to loopback exists and comes from loopback.
        let to = SocketAddr::new(Ipv4Addr::LOCALHOST.into(), 9);
        assert_eq!(route_source(to), Some(Ipv4Addr::LOCALHOST.into()));
        let auto = auto_interface();
        assert!(auto.address.is_ipv4(), "{auto:?}");
    }
}
