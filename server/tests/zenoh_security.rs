//! A secured Zenoh network, as a lab whose network leaves the machine runs it: a router with
//! TLS only, user/password authentication and access control (gateways may publish under
//! `lab/**`, the `tool` role may only subscribe and query), the real gateway connecting with
//! its `[zenoh_security]` credentials. A client without credentials cannot join; a tool with
//! the read-only role reads the rig's telemetry but what it publishes under `lab/rigs/*`
//! reaches no one. Certificates are made for the test (rcgen); everything is on loopback.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common::*;

struct Pki {
    ca: PathBuf,
    cert: PathBuf,
    key: PathBuf,
}

fn pki(dir: &Path) -> Pki {
    use rcgen::{BasicConstraints, CertificateParams, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca_key = KeyPair::generate().unwrap();
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let params = CertificateParams::new(vec!["127.0.0.1".to_string(), "localhost".to_string()]).unwrap();
    let key = KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, &ca, &ca_key).unwrap();
    let p = Pki { ca: dir.join("ca.pem"), cert: dir.join("router.pem"), key: dir.join("router.key") };
    std::fs::write(&p.ca, ca.pem()).unwrap();
    std::fs::write(&p.cert, cert.pem()).unwrap();
    std::fs::write(&p.key, key.serialize_pem()).unwrap();
    p
}

/// The router of docker/router-secure.json5, on a loopback TLS port with this test's files.
fn secured_router(port: u16, pki: &Pki, dictionary: &Path) -> zenoh::Config {
    let text = std::fs::read_to_string(format!("{}/../docker/router-secure.json5", env!("CARGO_MANIFEST_DIR")))
        .unwrap()
        .replace("tls/0.0.0.0:7448", &format!("tls/127.0.0.1:{port}"))
        .replace("/etc/zenoh/ca.pem", pki.ca.to_str().unwrap())
        .replace("/etc/zenoh/router.pem", pki.cert.to_str().unwrap())
        .replace("/etc/zenoh/router.key", pki.key.to_str().unwrap())
        .replace("/etc/zenoh/users.txt", dictionary.to_str().unwrap());
    zenoh::Config::from_json5(&text).unwrap()
}

fn client(port: u16, pki: &Pki, user: Option<(&str, &str)>) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tls/127.0.0.1:{port}\"]")).unwrap();
    c.insert_json5("connect/timeout_ms", "3000").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("transport/link/tls/root_ca_certificate", &format!("{:?}", pki.ca.to_str().unwrap())).unwrap();
    if let Some((u, p)) = user {
        c.insert_json5("transport/auth/usrpwd/user", &format!("{u:?}")).unwrap();
        c.insert_json5("transport/auth/usrpwd/password", &format!("{p:?}")).unwrap();
    }
    c
}

#[tokio::test(flavor = "multi_thread")]
async fn only_credentialed_gateways_publish_on_a_secured_network() {
    let dir = temp_dir("zenoh-secure");
    let pki = pki(&dir);
    let dictionary = dir.join("users.txt");
    std::fs::write(&dictionary, "gateway:gw-password\ntool:tool-password\n").unwrap();
    let port = free_port();
    let router = zenoh::open(secured_router(port, &pki, &dictionary)).await.unwrap();

    let cfg = dir.join("gw.toml");
    std::fs::write(
        &cfg,
        format!(
            "[zenoh_security]\nuser = \"gateway\"\npassword = \"gw-password\"\nroot_ca = {:?}\n",
            pki.ca.to_str().unwrap()
        ),
    )
    .unwrap();
    let data = dir.join("data");
    let gw = Gateway::start_with(
        &data,
        &["--zenoh-connect", &format!("tls/127.0.0.1:{port}"), "--config", cfg.to_str().unwrap()],
    );

    // A tool (read-only role) gets the gateway's telemetry over TLS.
    let tool = zenoh::open(client(port, &pki, Some(("tool", "tool-password")))).await.unwrap();
    let sub = tool.declare_subscriber("lab/rigs/sim/telemetry").await.unwrap();
    let first =
        tokio::time::timeout(Duration::from_secs(30), sub.recv_async()).await.expect("telemetry arrives").unwrap();
    assert!(String::from_utf8_lossy(&first.payload().to_bytes()).contains("\"samples\""));
    // (Undeclared: a subscriber nobody reads fills its channel, and zenoh then waits.)
    sub.undeclare().await.unwrap();

    // Without credentials: the router does not let it in.
    let anon = tokio::time::timeout(Duration::from_secs(30), zenoh::open(client(port, &pki, None))).await.unwrap();
    assert!(anon.is_err(), "a client without credentials joined the secured network");
    // Wrong password: the same. (Refused, or still not let in after 10 s: zenoh's client
    // retries a refused handshake.) The positive twin: the right password for that user joins
    // within the same 10 s, so a wrong one that times out was kept out, not merely slow.
    let open_as = |user: &'static str, password: &'static str| {
        tokio::time::timeout(Duration::from_secs(10), zenoh::open(client(port, &pki, Some((user, password)))))
    };
    let right = open_as("gateway", "gw-password").await;
    assert!(matches!(right, Ok(Ok(_))), "the right password did not join within 10 s");
    if let Ok(Ok(s)) = right {
        let _ = s.close().await;
    }
    let wrong = open_as("gateway", "guess").await;
    assert!(!matches!(wrong, Ok(Ok(_))), "a wrong password joined");

    // The tool's own publication under lab/rigs/* reaches no subscriber, while the gateway's
    // keep arriving. The positive twin on the same subscription: a put by a participant with
    // the gateway's credentials, sent after the forged one, does arrive (so the watch would
    // have seen the forgery had the access control let it through).
    let other = zenoh::open(client(port, &pki, Some(("tool", "tool-password")))).await.unwrap();
    let watch = other.declare_subscriber("lab/rigs/sim/telemetry").await.unwrap();
    let put =
        tool.put("lab/rigs/sim/telemetry", "FORGED by a tool").congestion_control(zenoh::qos::CongestionControl::Drop);
    let _ = tokio::time::timeout(Duration::from_secs(5), put).await;
    let peer = zenoh::open(client(port, &pki, Some(("gateway", "gw-password")))).await.unwrap();
    peer.put("lab/rigs/sim/telemetry", "PERMITTED by a gateway").await.unwrap();
    let (mut genuine, mut permitted) = (0, false);
    while genuine < 200 || !permitted {
        let s = tokio::time::timeout(Duration::from_secs(30), watch.recv_async()).await.expect("telemetry").unwrap();
        let text = String::from_utf8_lossy(&s.payload().to_bytes()).to_string();
        assert!(!text.contains("FORGED"), "the tool's put got through the access control");
        permitted |= text.contains("PERMITTED");
        genuine += 1;
        assert!(genuine < 100_000, "the permitted put never arrived");
    }
    let _ = peer.close().await;

    let _ = other.close().await;
    let _ = tool.close().await;
    gw.stop();
    let _ = router.close().await;
}
