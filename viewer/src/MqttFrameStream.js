/**
 * Frames straight from a broker's MQTT-over-WebSocket listener (`?mqtt=ws://HOST:PORT`), for a
 * bridge started with `--mqtt-frames`: no bridge in the browser's path, the broker fans out.
 *
 * Topics (docs/outputs/MQTT_FRAMES.md, schemas/frames.py): `{prefix}/{agent}/rig` holds the
 * retained rig (`{"type":"mqtt_rig","rig":id,"fps":…,"targets":[…]}`), `{prefix}/{agent}/frames`
 * carries one frame per tick (`{"type":"mqtt_frame","rig":id,"seq":n,"t":s,"utterance":…,
 * "weights":[…]}`, QoS 0).
 *
 * Same events as {@link FrameStream} (`state`, `rig`, `frame`), so the page treats both alike:
 * `rig` carries `{profile, fps, targets}`, `frame` carries `{seq, t, utterance, weights}`.
 * Drop policy: a frame of another rig than the one in force (the rig changed and its retained
 * message is on its way), a frame whose `seq` is not above the last, or whose weight count is not
 * the rig's, is dropped and counted; so are malformed messages. mqtt.js reconnects by itself
 * (1 s period); the last seq starts over with each rig.
 */
import mqtt from 'mqtt';
import { frameVerdict, parseMessage } from './frameCheck.js';

export class MqttFrameStream extends EventTarget {

	/** Largest message accepted, characters (a rig of 1,024 long names fits). */
	static MAX_MESSAGE_CHARS = 512 * 1024;

	/**
	 * @param {object} options
	 * @param {string} options.url broker WebSocket URL (`ws://HOST:PORT`, path `/mqtt` or none).
	 * @param {string} options.agent agent id.
	 * @param {string} [options.prefix='eca'] topic prefix.
	 */
	constructor( { url, agent, prefix = 'eca' } ) {

		super();
		this.url = url;
		this.agent = agent;
		this.prefix = prefix;
		/** @type {string} `connecting`, `open` (subscribed, no rig yet), `live`, `reconnecting`, `closed`. */
		this.state = 'closed';
		/** @type {object|null} the rig in force, as {@link FrameStream} gives it. */
		this.rig = null;
		/** @type {string|null} the rig id frames must carry. */
		this.rigId = null;
		this.lastSeq = - 1;
		this.connections = 0;
		this.dropped = { stale: 0, malformed: 0, otherRig: 0 };
		/** @type {import('mqtt').MqttClient|null} */
		this.client = null;

	}

	get rigTopic() {

		return `${ this.prefix }/${ this.agent }/rig`;

	}

	get framesTopic() {

		return `${ this.prefix }/${ this.agent }/frames`;

	}

	/** Connects and subscribes; mqtt.js keeps reconnecting until `close()`. */
	connect() {

		this.setState( 'connecting' );
		const client = mqtt.connect( this.url, { reconnectPeriod: 1000, connectTimeout: 10000, clean: true } );
		this.client = client;
		client.on( 'connect', () => {

			if ( client !== this.client ) return;
			client.subscribe( { [ this.rigTopic ]: { qos: 1 }, [ this.framesTopic ]: { qos: 0 } } );
			this.setState( this.rig ? 'live' : 'open' );

		} );
		client.on( 'reconnect', () => this.setState( 'reconnecting' ) );
		client.on( 'message', ( topic, payload ) => this.receive( topic, payload ) );

	}

	/** Closes the connection and stops reconnecting. */
	close() {

		this.client?.end( true );
		this.client = null;
		this.setState( 'closed' );

	}

	/**
	 * @private
	 * @param {string} state
	 */
	setState( state ) {

		this.state = state;
		this.dispatchEvent( new CustomEvent( 'state', { detail: { state, attempt: 0, retryIn: 0, closeReason: null } } ) );

	}

	/**
	 * @private
	 * @param {string} topic
	 * @param {Uint8Array} payload
	 */
	receive( topic, payload ) {

		const message = payload.length > MqttFrameStream.MAX_MESSAGE_CHARS ? null : parseMessage( new TextDecoder().decode( payload ) );
		if ( message === null ) {

			this.dropped.malformed ++;
			return;

		}

		if ( topic === this.rigTopic && message.type === 'mqtt_rig' ) {

			if ( ! Array.isArray( message.targets ) || ! message.targets.every( ( n ) => typeof n === 'string' )
				|| typeof message.rig !== 'string' || typeof message.fps !== 'number' ) {

				this.dropped.malformed ++;
				return;

			}

			this.rigId = message.rig;
			this.rig = { type: 'rig', agent: message.agent, profile: message.profile, fps: message.fps, targets: message.targets };
			this.lastSeq = - 1;
			this.connections ++;
			this.setState( 'live' );
			this.dispatchEvent( new CustomEvent( 'rig', { detail: this.rig } ) );
			return;

		}

		if ( topic === this.framesTopic && message.type === 'mqtt_frame' ) {

			const verdict = frameVerdict( message, this.rig, this.lastSeq, message.rig === this.rigId );
			if ( verdict !== null ) {

				this.dropped[ verdict ] ++;
				return;

			}

			this.lastSeq = message.seq;
			this.dispatchEvent( new CustomEvent( 'frame', {
				detail: { type: 'frame', seq: message.seq, t: message.t, utterance: message.utterance ?? null, weights: message.weights },
			} ) );
			return;

		}

		this.dropped.malformed ++;

	}

}
