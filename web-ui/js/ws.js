// A WebSocket subscription that reconnects (1, 2, 4 ... 10 s) and says honestly whether it is
// live: `onState('live' | 'connecting' | 'offline')`. Messages are JSON.

export class LiveSocket {
  constructor(sub, onMessage, onState) {
    this.sub = sub; this.onMessage = onMessage; this.onState = onState;
    this.delay = 1000; this.closed = false; this.open();
  }
  open() {
    if (this.closed) return;
    this.onState('connecting');
    const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/api/v1/ws';
    const ws = new WebSocket(url);
    this.ws = ws;
    ws.onopen = () => { ws.send(JSON.stringify({ op: 'subscribe', ...this.sub })); };
    ws.onmessage = (m) => {
      const v = JSON.parse(m.data);
      if (v.type === 'subscribed') { this.delay = 1000; this.onState('live'); }
      this.onMessage(v);
    };
    ws.onclose = () => {
      if (this.closed) return;
      this.onState('offline');
      setTimeout(() => this.open(), this.delay);
      this.delay = Math.min(this.delay * 2, 10000);
    };
    ws.onerror = () => {};
  }
  resubscribe(sub) {
    this.sub = sub;
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(JSON.stringify({ op: 'subscribe', ...sub }));
  }
  close() { this.closed = true; if (this.ws) this.ws.close(); }
}
