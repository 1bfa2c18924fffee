//! What a node process is told when it is launched (the launch file beside the
//! descriptor), and the zenoh client settings that follow from it.

use super::{Placement, RunId, setup_err};
use crate::dataflow::{Dataflow, Override};
use crate::executor::RunError;
use dallebot_shm::net::{Credentials, NetConfig, Tls};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;

/// What a launched node process needs to know besides the descriptor.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Launch {
    pub run: RunId,
    pub name: String,
    pub seed: u64,
    pub overrides: Vec<String>,
    pub fast: bool,
    pub placement: Placement,
    /// zenoh endpoints of this machine's daemon, for node processes with remote streams.
    pub router: Vec<String>,
    #[serde(default)]
    pub tls: Option<TlsPaths>,
    /// The `--auth` file of the machine the node runs on (set by its daemon).
    #[serde(default)]
    pub auth: Option<PathBuf>,
    /// Real hardware may move (`dallebot run --confirm`).
    #[serde(default)]
    pub confirmed: bool,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TlsPaths {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
    pub mutual: bool,
}

impl TlsPaths {
    pub fn to_tls(&self) -> Tls {
        Tls {
            root_ca: self.ca.clone(),
            certificate: self.cert.clone(),
            private_key: self.key.clone(),
            mutual: self.mutual,
        }
    }
}

pub(super) fn client_config(
    endpoints: &[String],
    tls: Option<&TlsPaths>,
    auth: Option<Credentials>,
) -> NetConfig {
    NetConfig {
        router: false,
        listen: vec![],
        connect: endpoints.to_vec(),
        tls: tls.map(TlsPaths::to_tls),
        connect_timeout: Duration::from_secs(3),
        auth,
        access_control: None,
    }
}

impl Launch {
    /// The run's dataflow from the descriptor text it was launched with: this launch's
    /// overrides, seed and name applied.
    pub fn dataflow(&self, source: &str, text: &str) -> Result<Dataflow, RunError> {
        let overrides = self
            .overrides
            .iter()
            .map(|o| Override::parse(o))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| setup_err(format!("{source}: a launch override: {e}")))?;
        let mut df = Dataflow::from_text(source, text, &crate::registry(), &overrides)
            .map_err(|d| setup_err(format!("{source} does not validate here:\n{d}")))?;
        df.seed = self.seed;
        df.name = self.name.clone();
        Ok(df)
    }
}
