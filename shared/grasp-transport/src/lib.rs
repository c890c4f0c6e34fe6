//! The one constructor of a cell's transport: [`join`] gives the backend the cell config's
//! `transport` names (iceoryx2 or zenoh) behind the [`Transport`] trait, so services and the
//! client never name a backend. [`CellView`] watches a cell from outside and [`clean_stale`]
//! tidies what crashed members left, for the launcher.

use grasp_cell_config::{CellConfig, TransportKind};
use grasp_wire::transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader};
use grasp_wire_iceoryx::Iceoryx;
use grasp_wire_zenoh::Zenoh;
use std::time::Duration;

pub use grasp_wire_zenoh::Router;

/// A member of a cell, over whichever backend its config names. One per process, so the
/// variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum AnyTransport {
    Iceoryx(Iceoryx),
    Zenoh(Zenoh),
}

/// Joins `cfg.cell` as the member `name` (e.g. "cnn-scorer/3").
pub fn join(cfg: &CellConfig, name: &str) -> Result<AnyTransport, WireError> {
    Ok(match cfg.transport {
        TransportKind::Iceoryx2 => AnyTransport::Iceoryx(Iceoryx::join(&cfg.cell, name)?),
        TransportKind::Zenoh => AnyTransport::Zenoh(Zenoh::join(cfg, name)?),
    })
}

/// What a process that joined or watched a cell must do last, once every transport, view and
/// router it had is dropped: stop zenoh's runtime threads, so that exiting never races them
/// (grasp_wire_zenoh::stop_runtime). iceoryx2 needs nothing.
pub fn before_exit() {
    grasp_wire_zenoh::stop_runtime();
}

/// Removes what crashed members of the cell left behind (iceoryx2's shared memory; a zenoh
/// cell keeps nothing outside its processes). Returns how many things were removed.
pub fn clean_stale(cfg: &CellConfig) -> Result<usize, WireError> {
    match cfg.transport {
        TransportKind::Iceoryx2 => Ok(Iceoryx::clean_dead_nodes(&cfg.cell)? + Iceoryx::purge_idle_cell(&cfg.cell)?),
        TransportKind::Zenoh => Ok(0),
    }
}

/// A cell's members, seen from outside it.
pub enum CellView {
    Iceoryx(String),
    Zenoh(Zenoh),
    /// A zenoh cell whose router does not answer: nobody is up.
    Down,
}

impl CellView {
    pub fn open(cfg: &CellConfig) -> Result<CellView, WireError> {
        Ok(match cfg.transport {
            TransportKind::Iceoryx2 => {
                grasp_cell_config::validate_cell_name(&cfg.cell).map_err(WireError::Transport)?;
                CellView::Iceoryx(cfg.cell.clone())
            }
            TransportKind::Zenoh => Zenoh::observe(cfg)?.map_or(CellView::Down, CellView::Zenoh),
        })
    }

    /// The live members now.
    pub fn live(&self) -> Result<Vec<Peer>, WireError> {
        match self {
            CellView::Iceoryx(cell) => Iceoryx::live_nodes(cell),
            CellView::Zenoh(z) => z.peers(),
            CellView::Down => Ok(Vec::new()),
        }
    }
}

/// A sender of either backend; a process has a handful (one per topic), so the zenoh variant's
/// larger size (its held bundle) does not matter.
#[allow(clippy::large_enum_variant)]
pub enum AnySender<H: WireHeader> {
    Iceoryx(<Iceoryx as Transport>::Sender<H>),
    Zenoh(<Zenoh as Transport>::Sender<H>),
}

pub enum AnyReceiver<H: WireHeader> {
    Iceoryx(<Iceoryx as Transport>::Receiver<H>),
    Zenoh(<Zenoh as Transport>::Receiver<H>),
}

impl<H: WireHeader> Sender<H> for AnySender<H> {
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        match self {
            AnySender::Iceoryx(s) => s.send(header, len, fill),
            AnySender::Zenoh(s) => s.send(header, len, fill),
        }
    }

    fn send_coalesced(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        match self {
            AnySender::Iceoryx(s) => s.send_coalesced(header, len, fill),
            AnySender::Zenoh(s) => s.send_coalesced(header, len, fill),
        }
    }

    fn flush(&mut self) -> Result<(), WireError> {
        match self {
            AnySender::Iceoryx(s) => s.flush(),
            AnySender::Zenoh(s) => s.flush(),
        }
    }

    fn receivers(&self) -> usize {
        match self {
            AnySender::Iceoryx(s) => s.receivers(),
            AnySender::Zenoh(s) => s.receivers(),
        }
    }
}

impl<H: WireHeader> Receiver<H> for AnyReceiver<H> {
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError> {
        match self {
            AnyReceiver::Iceoryx(r) => r.recv(f),
            AnyReceiver::Zenoh(r) => r.recv(f),
        }
    }

    fn dropped(&self) -> u64 {
        match self {
            AnyReceiver::Iceoryx(r) => r.dropped(),
            AnyReceiver::Zenoh(r) => r.dropped(),
        }
    }
}

impl Transport for AnyTransport {
    type Sender<H: WireHeader> = AnySender<H>;
    type Receiver<H: WireHeader> = AnyReceiver<H>;

    fn sender<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<AnySender<H>, WireError> {
        Ok(match self {
            AnyTransport::Iceoryx(t) => AnySender::Iceoryx(t.sender(topic, qos)?),
            AnyTransport::Zenoh(t) => AnySender::Zenoh(t.sender(topic, qos)?),
        })
    }

    fn receiver<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<AnyReceiver<H>, WireError> {
        Ok(match self {
            AnyTransport::Iceoryx(t) => AnyReceiver::Iceoryx(t.receiver(topic, qos)?),
            AnyTransport::Zenoh(t) => AnyReceiver::Zenoh(t.receiver(topic, qos)?),
        })
    }

    fn peers(&self) -> Result<Vec<Peer>, WireError> {
        match self {
            AnyTransport::Iceoryx(t) => t.peers(),
            AnyTransport::Zenoh(t) => t.peers(),
        }
    }

    fn wait(&self, d: Duration) -> Result<(), Stop> {
        match self {
            AnyTransport::Iceoryx(t) => t.wait(d),
            AnyTransport::Zenoh(t) => t.wait(d),
        }
    }

    fn wakes_on_arrival(&self) -> bool {
        match self {
            AnyTransport::Iceoryx(t) => t.wakes_on_arrival(),
            AnyTransport::Zenoh(t) => t.wakes_on_arrival(),
        }
    }
}
