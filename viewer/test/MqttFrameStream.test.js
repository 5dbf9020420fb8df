// Unit tests of MQTT frame handling; no broker: receive() is fed directly.
import assert from 'node:assert/strict';
import { test } from 'node:test';
import { MqttFrameStream } from '../src/MqttFrameStream.js';

const bytes = ( obj ) => new TextEncoder().encode( typeof obj === 'string' ? obj : JSON.stringify( obj ) );
const rig = ( id, targets = [ 'happy', 'mouthOpen' ] ) => bytes( { type: 'mqtt_rig', version: 1, agent: 'a', profile: 'emotion', fps: 30, rig: id, targets } );
const frame = ( id, seq, weights = [ 0, 0.5 ] ) => bytes( { type: 'mqtt_frame', version: 1, rig: id, seq, t: seq / 30, utterance: null, weights } );

function collect( stream ) {

	const seen = [];
	for ( const type of [ 'rig', 'frame' ] ) stream.addEventListener( type, ( e ) => seen.push( [ type, e.detail ] ) );
	return seen;

}

test( 'frames of the rig in force pass in increasing seq', () => {

	const s = new MqttFrameStream( { url: 'ws://unused', agent: 'a' } );
	const seen = collect( s );
	s.receive( 'eca/a/frames', frame( 'r1', 1 ) ); // before any rig
	s.receive( 'eca/a/rig', rig( 'r1' ) );
	s.receive( 'eca/a/frames', frame( 'r1', 2 ) );
	s.receive( 'eca/a/frames', frame( 'r1', 2 ) ); // stale
	s.receive( 'eca/a/frames', frame( 'r0', 3 ) ); // another rig
	s.receive( 'eca/a/frames', frame( 'r1', 4, [ 1 ] ) ); // wrong length
	s.receive( 'eca/a/frames', frame( 'r1', 5 ) );
	assert.deepEqual( seen.map( ( [ type, d ] ) => type === 'frame' ? d.seq : d.targets.join( ',' ) ), [ 'happy,mouthOpen', 2, 5 ] );
	assert.deepEqual( s.dropped, { stale: 1, malformed: 0, otherRig: 3 } );
	assert.equal( s.state, 'live' );
	assert.deepEqual( seen[ 1 ][ 1 ].weights, [ 0, 0.5 ] );

} );

test( 'a new rig starts the seq over; garbage is counted, never thrown', () => {

	const s = new MqttFrameStream( { url: 'ws://unused', agent: 'a', prefix: 'site' } );
	const seen = collect( s );
	s.receive( 'site/a/rig', rig( 'r1' ) );
	s.receive( 'site/a/frames', frame( 'r1', 10 ) );
	s.receive( 'site/a/rig', rig( 'r2', [ 'aa' ] ) );
	s.receive( 'site/a/frames', frame( 'r2', 3, [ 0.2 ] ) );
	s.receive( 'site/a/frames', bytes( 'not json' ) );
	s.receive( 'site/a/rig', bytes( { type: 'mqtt_rig', rig: 'x', fps: 30, targets: [ 1 ] } ) );
	assert.deepEqual( seen.filter( ( [ t ] ) => t === 'frame' ).map( ( [ , d ] ) => d.seq ), [ 10, 3 ] );
	assert.equal( s.dropped.malformed, 2 );
	assert.equal( s.rigTopic, 'site/a/rig' );

} );
